"""Pictures of rollouts: MuJoCo's offscreen renderer, animated GIFs and filmstrips.

Any task's rollout, MJX or native, records the simulated configuration after each step in
``Trace.qpos`` [T, nq]; ``trace_frames`` replays it through native kinematics
(``mujoco.mj_forward``) and draws it with ``mujoco.Renderer``. No physics is re-run, so the
pictures show exactly what the rollout simulated.

Needs an OpenGL backend: on a Linux machine without a display set ``MUJOCO_GL=egl`` (Mesa or
NVIDIA) *before* ``mujoco`` is first imported (``experiments`` and the tests do). Writing GIFs
and PNGs needs Pillow (the ``render`` extra). ``available()`` says why rendering cannot work
here, so callers can write "not rendered" and carry on::

    from jaxasm.sim import render, tasks
    task = tasks.load("pool")
    trace = task.rollout(task.model, task.reset(task.model, key), params)
    frames = render.trace_frames(task, trace)            # uint8 [F, H, W, 3]
    render.save_gif("pool.gif", frames)
    render.save_png("pool.png", render.filmstrip(frames))
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free camera looking at ``lookat`` [3] (m) from ``distance`` (m), ``azimuth`` and
    ``elevation`` (deg), MuJoCo's ``mjvCamera`` convention."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float

    def __post_init__(self):
        if len(self.lookat) != 3 or not np.all(np.isfinite(self.lookat)):
            raise ValueError(f"lookat must be 3 finite numbers, got {self.lookat!r}")
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"distance must be positive, got {self.distance!r}")


# Framed by eye on each scene's home keyframe: the robot's hand and the task's object in view.
CAMERAS: dict[str, Camera] = {
    "pool": Camera((0.85, 0.0, 0.1), 2.2, 80.0, -30.0),
    "box_flip": Camera((0.5, -0.1, 0.06), 0.7, 160.0, -20.0),
    "grasp": Camera((0.6, 0.0, 0.1), 1.0, 135.0, -25.0),
    "drill": Camera((0.62, 0.0, 0.1), 1.1, 135.0, -25.0),
    "cap": Camera((0.6, 0.0, 0.25), 0.8, 135.0, -15.0),
    "pour": Camera((0.6, 0.12, 0.12), 1.2, 135.0, -25.0),
    "via_reach": Camera((0.5, 0.05, 0.2), 1.3, 135.0, -25.0),
    "head": Camera((0.2, 0.25, 0.4), 1.8, -70.0, -15.0),
    "arm": Camera((0.35, 0.1, 0.25), 1.6, 135.0, -25.0),
}


def available() -> str | None:
    """``None`` when frames can be rendered and saved here, else the reason (one line)."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return "Pillow is not installed (pip install 'jaxasm[render]')"
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8) as renderer:
            renderer.render()
    except Exception as err:  # noqa: BLE001 - any GL failure means "not rendered", with why
        hint = " (on a machine without a display, set MUJOCO_GL=egl before importing mujoco)"
        return f"no OpenGL context: {type(err).__name__}: {err}{hint}"
    return None


def _mjv_camera(mj_model: mujoco.MjModel, camera: Camera | str | None) -> mujoco.MjvCamera | str:
    if isinstance(camera, str):  # a camera of the model, by name
        if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"camera {camera!r} is not a camera of the model")
        return camera
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(mj_model, cam)
    if camera is not None:
        cam.lookat[:] = camera.lookat
        cam.distance, cam.azimuth, cam.elevation = camera.distance, camera.azimuth, camera.elevation
    return cam


def render_qpos(
    mj_model: mujoco.MjModel,
    qpos,
    *,
    camera: Camera | str | None = None,
    width: int = 320,
    height: int = 240,
) -> np.ndarray:
    """Draw the configurations ``qpos`` [F, nq] of ``mj_model``; uint8 frames [F, H, W, 3].

    ``camera``: a ``Camera``, the name of a camera of the model, or ``None`` (MuJoCo's default
    free camera, which frames the whole model). Non-finite rows (a diverged rollout) repeat the
    last finite configuration, so a picture never shows a NaN pose.
    """
    q = np.asarray(qpos, np.float64)
    if q.ndim != 2 or q.shape[1] != mj_model.nq:
        raise ValueError(f"qpos must be [F, nq={mj_model.nq}], got shape {q.shape}")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    offscreen = mj_model.vis.global_
    if width > offscreen.offwidth or height > offscreen.offheight:
        raise ValueError(
            f"{width} x {height} exceeds the model's offscreen buffer "
            f"{offscreen.offwidth} x {offscreen.offheight} (<visual><global offwidth=...>)"
        )
    cam = _mjv_camera(mj_model, camera)
    data = mujoco.MjData(mj_model)
    last = mj_model.qpos0.copy()
    frames = np.empty((len(q), height, width, 3), np.uint8)
    with mujoco.Renderer(mj_model, height, width) as renderer:
        for i, row in enumerate(q):
            if np.all(np.isfinite(row)):
                last = row
            data.qpos[:] = last
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera=cam)
            frames[i] = renderer.render()
    return frames


def frame_steps(n_steps: int, n_frames: int) -> np.ndarray:
    """[min(n_frames, n_steps)] evenly spaced step indices from 0 to ``n_steps - 1``."""
    if n_steps < 1 or n_frames < 1:
        raise ValueError(f"n_steps and n_frames must be >= 1, got {n_steps}, {n_frames}")
    return np.unique(np.round(np.linspace(0, n_steps - 1, min(n_frames, n_steps))).astype(int))


def trace_frames(
    task,
    trace,
    *,
    index: int | None = None,
    n_frames: int = 24,
    steps=None,
    camera: Camera | str | None = None,
    width: int = 320,
    height: int = 240,
) -> np.ndarray:
    """Frames [F, H, W, 3] uint8 of one rollout of ``task`` (a ``tasks.Task``).

    Args:
        task: the loaded task the trace came from (its ``mj_model`` draws it).
        trace: a ``Trace`` with ``qpos`` [T, nq], or a batch [B, T, nq] with ``index``.
        index: which rollout of a batched trace.
        n_frames: frames evenly spaced over the rollout (ignored with ``steps``).
        steps: explicit step indices [F] to draw.
        camera: default ``CAMERAS[task.name]`` (else MuJoCo's default free camera).
        width, height: pixels.

    Raises:
        ValueError: the trace has no ``qpos``, a batched trace without ``index``, or a step
            index out of range.
    """
    if getattr(trace, "qpos", None) is None:
        raise ValueError(f"the trace of task {task.name!r} records no qpos; nothing to render")
    q = np.asarray(trace.qpos)
    if q.ndim == 3:
        if index is None:
            raise ValueError(f"trace is a batch of {q.shape[0]} rollouts; pass index=")
        q = q[index]
    elif index is not None:
        raise ValueError("index= given for an unbatched trace")
    if q.ndim != 2:
        raise ValueError(f"trace.qpos must be [T, nq] or [B, T, nq], got shape {q.shape}")
    steps = frame_steps(len(q), n_frames) if steps is None else np.asarray(steps, int)
    if steps.ndim != 1 or steps.size == 0 or steps.min() < 0 or steps.max() >= len(q):
        raise ValueError(f"steps must be indices in [0, {len(q)}), got {steps!r}")
    camera = CAMERAS.get(task.name) if camera is None else camera
    return render_qpos(task.mj_model, q[steps], camera=camera, width=width, height=height)


def label(frames, text: str, *, color=(255, 255, 255)) -> np.ndarray:
    """``frames`` [..., H, W, 3] with ``text`` written in the top-left corner of each."""
    from PIL import Image, ImageDraw

    frames = np.asarray(frames, np.uint8)
    flat = frames.reshape(-1, *frames.shape[-3:]).copy()
    for i, frame in enumerate(flat):
        image = Image.fromarray(frame)
        draw = ImageDraw.Draw(image)
        draw.rectangle((0, 0, 7 * len(text) + 8, 16), fill=(0, 0, 0))
        draw.text((4, 2), text, fill=color)
        flat[i] = np.asarray(image)
    return flat.reshape(frames.shape)


def mark(frames, marked, *, color=(230, 40, 40), width: int = 4) -> np.ndarray:
    """``frames`` [F, H, W, 3] with a coloured border on the frames where ``marked`` [F] is True
    (e.g. the steps at which a skill switched)."""
    frames = np.asarray(frames, np.uint8).copy()
    marked = np.asarray(marked, bool)
    if marked.shape != frames.shape[:1]:
        raise ValueError(f"marked must be [{len(frames)}] bool, got shape {marked.shape}")
    w = width
    sel = frames[marked]
    sel[:, :w], sel[:, -w:], sel[:, :, :w], sel[:, :, -w:] = color, color, color, color
    frames[marked] = sel
    return frames


def side_by_side(*clips) -> np.ndarray:
    """Clips [F_i, H, W_i, 3] placed left to right; shorter clips hold their last frame."""
    if not clips:
        raise ValueError("side_by_side needs at least one clip")
    clips = [np.asarray(c, np.uint8) for c in clips]
    heights = {c.shape[1] for c in clips}
    if len(heights) != 1 or any(c.ndim != 4 for c in clips):
        shapes = [c.shape for c in clips]
        raise ValueError(f"clips must be [F, H, W, 3] of one height, got {shapes}")
    n = max(len(c) for c in clips)
    padded = [np.concatenate([c, np.repeat(c[-1:], n - len(c), 0)]) for c in clips]
    return np.concatenate(padded, axis=2)


def filmstrip(frames, n: int = 6, *, columns: int | None = None) -> np.ndarray:
    """``n`` evenly spaced frames of [F, H, W, 3] tiled into one image, ``columns`` per row
    (default all in one row)."""
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(f"frames must be [F, H, W, 3] with F >= 1, got shape {frames.shape}")
    picked = frames[frame_steps(len(frames), n)]
    columns = len(picked) if columns is None else columns
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    rows = -(-len(picked) // columns)
    pad = rows * columns - len(picked)
    tiles = np.concatenate([picked, np.full((pad, *picked.shape[1:]), 255, np.uint8)])
    h, w = picked.shape[1:3]
    grid = tiles.reshape(rows, columns, h, w, 3).transpose(0, 2, 1, 3, 4)
    return grid.reshape(rows * h, columns * w, 3)


def save_gif(path, frames, *, fps: float = 10.0) -> Path:
    """Write frames [F, H, W, 3] as a looping animated GIF (Pillow); returns the path."""
    from PIL import Image

    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(f"frames must be [F, H, W, 3] with F >= 1, got shape {frames.shape}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    images = [Image.fromarray(f) for f in frames]
    path = Path(path)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path


def save_png(path, image) -> Path:
    """Write one image [H, W, 3] uint8 as PNG (Pillow); returns the path."""
    from PIL import Image

    image = np.asarray(image, np.uint8)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"image must be [H, W, 3], got shape {image.shape}")
    path = Path(path)
    Image.fromarray(image).save(path)
    return path
