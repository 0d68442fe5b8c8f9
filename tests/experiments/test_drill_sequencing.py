"""The drill sequencing experiment (Sec. 5.4.4-5.4.5) at quick scale honours its contract."""

import json

import pytest


@pytest.mark.slow
def test_drill_sequencing_quick_run(tmp_path):
    """The whole experiment (MJX, ~2.5-4 min on 2 CPU cores): contract keys (>= 40 trials per
    mode, per-location rates), sequencing helps, and F_des is continuous at the switches of the
    real trials."""
    from experiments import drill_sequencing

    drill_sequencing.main(["--quick", "--out", str(tmp_path)])
    out = tmp_path / "drill_sequencing"
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("success_rate_sequencing", "success_rate_default", "n_trials"):
        assert metrics[key] is not None
    assert metrics["n_trials"] >= 40
    for key in ("per_location_sequencing", "per_location_default"):
        assert set(metrics[key]) == {"nominal", "left", "right", "far", "near", "moved"}
    assert metrics["success_rate_sequencing"] > metrics["success_rate_default"]
    assert metrics["selection_accuracy_likelihood"] > metrics["selection_accuracy_distance"]
    assert metrics["prediction_jump_at_switch_n"] < 0.1 * metrics["prediction_jump_restart_n"]
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs == {"drill_sequencing_traces.png", "drill_sequencing_success.png", "sequence.png"}
