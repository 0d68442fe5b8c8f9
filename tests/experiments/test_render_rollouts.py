"""``experiments._render.save_rollouts``: the report's pictures, and "not rendered" without GL."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # ``experiments`` is a top-level folder, not part of the wheel
    sys.path.insert(0, str(ROOT))

from experiments import _render  # noqa: E402
from jaxasm.sim import render, tasks  # noqa: E402

PIL = pytest.importorskip("PIL.Image")

SCENE = """
<mujoco><worldbody><light pos="0 0 3"/><geom type="plane" size="2 2 0.1"/>
<body name="b" pos="0 0 0.2"><freejoint/><geom type="sphere" size="0.1" rgba="1 0 0 1"/></body>
</worldbody></mujoco>
"""


@pytest.fixture
def setup(tmp_path):
    mj_model = mujoco.MjModel.from_xml_string(SCENE)
    task = SimpleNamespace(name="ball", mj_model=mj_model)
    q = np.tile(mj_model.qpos0, (2, 12, 1))
    q[:, :, 0] = np.linspace(0.0, 0.5, 12)  # the ball rolls along x
    trace = tasks.Trace(None, None, None, None, None, q)
    return SimpleNamespace(dir=tmp_path), task, trace


def test_clips_side_by_side_with_marks(setup):
    if (reason := render.available()) is not None:
        pytest.skip(reason)
    args, task, trace = setup
    marked = np.zeros(12, bool)
    marked[5] = True  # between drawn steps 4 and 6 (n_frames = 4: steps 0, 4, 7, 11)
    entry = _render.save_rollouts(
        args, task, {"a": (trace, 0), "b": trace.qpos[1]}, "roll", "a ball", n_frames=4,
        marks={"a": marked},
    )  # fmt: skip
    assert entry["gif"] == "roll.gif" and entry["caption"] == "a ball"
    assert json.loads((args.dir / "renders.json").read_text()) == {"roll": entry}
    with PIL.open(args.dir / "roll.gif") as gif:
        assert gif.n_frames == 4 and gif.size == (640, 240)  # two 320 x 240 clips
    strip = np.asarray(PIL.open(args.dir / "roll.png").convert("RGB"))
    assert strip.shape == (480, 4 * 320, 3)  # one row per clip, the 4 frames each
    red = np.all(strip[:, :, :] == (230, 40, 40), axis=-1)
    border = lambda row, col: red[row * 240 + 120, col * 320 + 1]  # noqa: E731
    assert [border(0, c) for c in range(4)] == [False, False, True, False]  # frame of step 7
    assert not any(border(1, c) for c in range(4))


def test_not_rendered_is_recorded_and_nothing_written(setup, monkeypatch):
    args, task, trace = setup
    monkeypatch.setattr(render, "available", lambda: "no OpenGL context: test")
    entry = _render.save_rollouts(args, task, {"a": (trace, 0)}, "roll", "a ball")
    assert entry == {"not_rendered": "no OpenGL context: test", "caption": "a ball"}
    assert json.loads((args.dir / "renders.json").read_text()) == {"roll": entry}
    assert not list(args.dir.glob("*.gif")) and not list(args.dir.glob("*.png"))


def test_nothing_to_show_or_a_failed_drawing_is_recorded_not_raised(setup):
    """The experiment goes on: no clips (e.g. no failure to show), or an error while drawing
    (here a trace without qpos), end as a "not rendered" entry that says why."""
    args, task, trace = setup
    entry = _render.save_rollouts(args, task, {}, "none", "nothing")
    assert entry["not_rendered"] == "no rollout to show in this run"
    if render.available() is None:
        bad = tasks.Trace(None, None, None, None, None)
        entry = _render.save_rollouts(args, task, {"a": bad}, "bad", "broken")
        assert entry["not_rendered"].startswith("rendering failed: ValueError")
    assert not list(args.dir.glob("*.gif"))
