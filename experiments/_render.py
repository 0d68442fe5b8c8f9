"""Rendered rollouts for the report: an animated GIF and a filmstrip per experiment picture.

``save_rollouts`` draws labelled clips of one task side by side (``jaxasm.sim.render``) and
records them in ``DIR/<name>/renders.json``, which ``experiments.reproduce`` puts into
``REPORT.md`` next to the experiment's plots. Without Pillow or an OpenGL context nothing is
drawn: the file records why ("not rendered: ...") and the experiment carries on.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from experiments._common import log

RENDERS = "renders.json"


def _record(out_dir: Path, name: str, entry: dict) -> None:
    path = Path(out_dir) / RENDERS
    entries = json.loads(path.read_text()) if path.exists() else {}
    entries[name] = entry
    path.write_text(json.dumps(entries, indent=2) + "\n")


def save_rollouts(
    args,
    task,
    clips: dict,
    name: str,
    caption: str,
    *,
    n_frames: int = 24,
    marks: dict | None = None,
    cameras: dict | None = None,
    fps: float = 8.0,
) -> dict:
    """Render ``clips`` of ``task`` side by side into ``DIR/<name>.gif`` and ``DIR/<name>.png``.

    Args:
        args: the experiment's parsed arguments (``args.dir``).
        task: the loaded ``tasks.Task`` the traces came from.
        clips: ``{label: trace}`` or ``{label: (batched trace, index)}``, drawn left to right;
            a trace is a ``tasks.Trace`` or its ``qpos`` array itself ([T, nq] / [B, T, nq]).
        name: file stem.
        caption: one line under the picture in the report (what to look at).
        n_frames: frames per clip, evenly spaced over its rollout.
        marks: optional ``{label: [T] bool}``; frames at marked steps get a red border (e.g. a
            skill switch).
        cameras: optional ``{label: camera}`` (``render.Camera`` or a model camera's name);
            default ``render.CAMERAS[task.name]``.
        fps: GIF frame rate.

    Returns:
        The ``renders.json`` entry: ``{"gif", "png", "caption", "seconds"}`` or
        ``{"not_rendered": reason, "caption"}``.
    """
    from jaxasm.sim import render

    reason = render.available() or (None if clips else "no rollout to show in this run")
    if reason is None:
        try:
            return _draw(args, task, clips, name, caption, n_frames, marks, cameras, fps)
        except Exception as err:  # noqa: BLE001 - a picture must not cost the experiment
            reason = f"rendering failed: {type(err).__name__}: {err}"
    entry = {"not_rendered": reason, "caption": caption}
    log(f"{name}: not rendered ({reason})")
    _record(args.dir, name, entry)
    return entry


def _draw(args, task, clips, name, caption, n_frames, marks, cameras, fps) -> dict:
    from jaxasm.sim import render

    start = time.perf_counter()
    drawn = []
    for label, clip in clips.items():
        pair = isinstance(clip, tuple) and not hasattr(clip, "_fields")  # not a Trace itself
        trace, index = clip if pair else (clip, None)
        if not hasattr(trace, "qpos"):
            trace = SimpleNamespace(qpos=trace)
        if trace.qpos is None:
            raise ValueError(f"the trace of clip {label!r} records no qpos")
        qpos = np.asarray(trace.qpos if index is None else trace.qpos[index])
        steps = render.frame_steps(len(qpos), n_frames)
        camera = (cameras or {}).get(label)
        frames = render.trace_frames(task, trace, index=index, steps=steps, camera=camera)
        if marks and label in marks:
            marked = np.asarray(marks[label], bool)
            # a switch between two drawn frames marks the next drawn one
            hit = np.array([marked[a + 1 : b + 1].any() for a, b in zip(steps[:-1], steps[1:])])
            frames = render.mark(frames, np.concatenate([[marked[steps[0]]], hit]))
        drawn.append(render.label(frames, label))
    movie = render.side_by_side(*drawn)
    gif = render.save_gif(args.dir / f"{name}.gif", movie, fps=fps)
    strip = np.concatenate([render.filmstrip(clip, 6) for clip in drawn], axis=0)
    png = render.save_png(args.dir / f"{name}.png", strip)
    seconds = round(time.perf_counter() - start, 2)
    entry = {"gif": gif.name, "png": png.name, "caption": caption, "seconds": seconds}
    log(f"rendered {gif} and {png} ({len(drawn)} clips, {seconds} s)")
    _record(args.dir, name, entry)
    return entry


def render_policies(args, task, state, policies: dict, name: str, caption: str, **kwargs) -> dict:
    """Roll out every policy of ``policies`` (``{label: params}``, one pytree structure) from
    ``state`` in one batched, jitted program and ``save_rollouts`` them side by side (nothing is
    compiled when rendering cannot work here)."""
    import jax
    import jax.numpy as jnp

    from jaxasm.sim import render

    if render.available() is not None:
        return save_rollouts(args, task, {}, name, caption)  # records "not rendered" and why
    stacked = jax.tree.map(lambda *p: jnp.stack(p), *policies.values())
    run = jax.jit(jax.vmap(task.rollout, in_axes=(None, None, 0)))
    trace = jax.device_get(run(task.model, state, stacked))
    clips = {label: (trace, i) for i, label in enumerate(policies)}
    return save_rollouts(args, task, clips, name, caption, **kwargs)
