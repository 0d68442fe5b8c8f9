"""``jaxasm.sim.render``: MuJoCo's offscreen renderer on recorded configurations, and the
animation and filmstrip writers, checked against NumPy tilings and Pillow's own reading."""

from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from jaxasm.sim import render, tasks

PIL = pytest.importorskip("PIL.Image")

# A red box on a free joint in front of a fixed camera on a grey floor.
SCENE = """
<mujoco>
  <worldbody>
    <light pos="0 0 3"/>
    <geom type="plane" size="2 2 0.1" rgba="0.5 0.5 0.5 1"/>
    <camera name="front" pos="0 -1.5 0.3" xyaxes="1 0 0 0 0.2 1"/>
    <body name="box" pos="0 0 0.2">
      <freejoint/>
      <geom type="box" size="0.15 0.15 0.15" rgba="1 0 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def scene():
    if (reason := render.available()) is not None:
        pytest.skip(reason)
    return mujoco.MjModel.from_xml_string(SCENE)


def red_pixels(frame) -> int:
    f = frame.astype(int)
    return int(np.sum((f[..., 0] > 120) & (f[..., 1] < 60) & (f[..., 2] < 60)))


def test_frames_show_each_configuration(scene):
    """The box in view, then moved 5 m away, then NaN (a diverged step repeats the last finite
    configuration), then back: frames differ exactly where the configuration does."""
    q0 = scene.qpos0.copy()
    away = q0.copy()
    away[0] = 5.0
    nan = np.full_like(q0, np.nan)
    frames = render.render_qpos(scene, np.stack([q0, away, nan, q0]), camera="front", width=64,
                                height=48)  # fmt: skip
    assert frames.shape == (4, 48, 64, 3) and frames.dtype == np.uint8
    assert red_pixels(frames[0]) > 100 and red_pixels(frames[1]) == 0
    np.testing.assert_array_equal(frames[2], frames[1])
    np.testing.assert_array_equal(frames[3], frames[0])


def test_free_camera_and_bad_input(scene):
    q = scene.qpos0[None]
    cam = render.Camera((0.0, 0.0, 0.2), 1.0, 90.0, -10.0)
    assert red_pixels(render.render_qpos(scene, q, camera=cam, width=64, height=48)[0]) > 100
    with pytest.raises(ValueError, match="qpos"):
        render.render_qpos(scene, scene.qpos0, camera=cam)
    with pytest.raises(ValueError, match="not a camera"):
        render.render_qpos(scene, q, camera="nope")
    with pytest.raises(ValueError, match="offscreen buffer"):
        render.render_qpos(scene, q, width=4096)
    with pytest.raises(ValueError, match="width"):
        render.render_qpos(scene, q, width=0)
    with pytest.raises(ValueError, match="distance"):
        render.Camera((0.0, 0.0, 0.0), -1.0, 0.0, 0.0)


def test_trace_frames_picks_steps_and_checks_the_trace(scene):
    task = SimpleNamespace(name="mine", mj_model=scene)
    q = np.tile(scene.qpos0, (10, 1))
    q[5:, 0] = 5.0  # the box leaves the view from step 5
    frames = render.trace_frames(task, SimpleNamespace(qpos=q), steps=[0, 7], camera="front",
                                 width=32, height=24)  # fmt: skip
    assert red_pixels(frames[0]) > 0 and red_pixels(frames[1]) == 0
    np.testing.assert_array_equal(render.frame_steps(10, 4), [0, 3, 6, 9])
    np.testing.assert_array_equal(render.frame_steps(3, 40), [0, 1, 2])
    batch = SimpleNamespace(qpos=q[None].repeat(2, 0))
    assert render.trace_frames(task, batch, index=1, n_frames=3, width=16, height=12).shape == (
        3,
        12,
        16,
        3,
    )
    with pytest.raises(ValueError, match="index"):
        render.trace_frames(task, batch)
    with pytest.raises(ValueError, match="no qpos"):
        render.trace_frames(task, tasks.Trace(None, None, None, None, None))
    with pytest.raises(ValueError, match="steps"):
        render.trace_frames(task, SimpleNamespace(qpos=q), steps=[10])


def test_filmstrip_side_by_side_and_mark_are_exact_tilings():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (5, 4, 6, 3), dtype=np.uint8)
    strip = render.filmstrip(frames, 3)  # frames 0, 2, 4 in one row
    np.testing.assert_array_equal(strip, np.concatenate(frames[[0, 2, 4]], axis=1))
    grid = render.filmstrip(frames, 5, columns=2)  # 3 rows, the last padded white
    assert grid.shape == (12, 12, 3)
    np.testing.assert_array_equal(grid[8:, :6], frames[4])
    assert np.all(grid[8:, 6:] == 255)
    both = render.side_by_side(frames, frames[:2])
    np.testing.assert_array_equal(both[:, :, :6], frames)
    np.testing.assert_array_equal(both[4, :, 6:], frames[1])  # the short clip holds its last
    marked = render.mark(frames, [False, True, False, False, False], width=1)
    np.testing.assert_array_equal(marked[[0, 2, 3, 4]], frames[[0, 2, 3, 4]])
    np.testing.assert_array_equal(marked[1, 1:-1, 1:-1], frames[1, 1:-1, 1:-1])
    assert np.all(marked[1, 0] == (230, 40, 40)) and np.all(marked[1, :, -1] == (230, 40, 40))
    with pytest.raises(ValueError, match="marked"):
        render.mark(frames, [True])
    with pytest.raises(ValueError, match="one height"):
        render.side_by_side(frames, frames[:, :2])


def test_gif_and_png_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (3, 8, 10, 3), dtype=np.uint8)
    gif = render.save_gif(tmp_path / "a.gif", frames, fps=4)
    with PIL.open(gif) as im:
        assert im.n_frames == 3 and im.size == (10, 8) and im.info["duration"] == 250
    png = render.save_png(tmp_path / "a.png", frames[0])
    np.testing.assert_array_equal(np.asarray(PIL.open(png).convert("RGB")), frames[0])
    labelled = render.label(frames, "hi")
    assert labelled.shape == frames.shape and np.any(labelled[:, :16] != frames[:, :16])
    np.testing.assert_array_equal(labelled[:, :, :0], frames[:, :, :0])
    with pytest.raises(ValueError, match="fps"):
        render.save_gif(tmp_path / "b.gif", frames, fps=0)
    with pytest.raises(ValueError, match="image"):
        render.save_png(tmp_path / "b.png", frames)


def test_without_gl_available_says_why():
    """MuJoCo reads MUJOCO_GL at import: with rendering disabled, ``available`` gives a reason
    instead of raising, and points at the variable."""
    env = {**os.environ, "MUJOCO_GL": "disable"}
    code = "from jaxasm.sim import render; print(repr(render.available()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "no OpenGL context" in out.stdout and "MUJOCO_GL=egl" in out.stdout
