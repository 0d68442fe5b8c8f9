"""The failure_detection experiment's bookkeeping (recall, false positives, detection and lead
times) against a hand count, and the batched detector it uses (``asm.detect_failures``) against
Table 5.1 on a planted failure."""

import jax.numpy as jnp
import numpy as np
import pytest

fd = pytest.importorskip("experiments.failure_detection")

from jaxasm import asm  # noqa: E402


def test_summary_counts_by_hand():
    success = np.array([True, True, True, False, False, False])
    failed = np.array([False, True, False, True, True, False])
    step = np.array([-1, 10, -1, 20, 50, -1])
    gamma = np.zeros((6, 40))
    gamma[3, 29] = 1.0  # failure 3 rose to 1 rad at sim step 29 (t = 30 * dt_sim) and fell back
    res = fd.summarise(failed, step, success, gamma, dt_sample=0.04, dt_sim=0.1)
    assert res["recall"] == pytest.approx(2 / 3)
    assert res["false_positive_rate"] == pytest.approx(1 / 3)
    assert res["mean_detection_time_s"] == pytest.approx((20 * 0.04 + 50 * 0.04) / 2)
    assert res["n_detected"] == 2 and res["n_false_positives"] == 1
    assert res["n_rose_and_fell"] == 1
    assert res["mean_lead_before_fall_s"] == pytest.approx(30 * 0.1 - 20 * 0.04)


def test_detect_finds_a_planted_failure_at_the_expected_step():
    rng = np.random.default_rng(0)
    train = rng.normal(size=(40, 100, 12)).astype(np.float32)
    stats = asm.fit_statistics(jnp.asarray(train), jnp.zeros(40), 1.0)
    good = rng.normal(size=(100, 12)).astype(np.float32) * 0.5
    bad = good.copy()
    bad[30:, :7] += 100.0  # 7 > m = 5 signals far out from step 30 on
    failed, step = asm.detect_failures(stats, np.stack([good, bad]), 1e-8, 3, 5)
    np.testing.assert_array_equal(failed, [False, True])
    assert step[1] == 32  # out at 30, 31, 32: n = 3 consecutive steps
    short = good.copy()
    short[30:32, :7] += 100.0  # only n - 1 steps out
    assert not asm.detect_failures(stats, short[None], 1e-8, 3, 5)[0][0]
