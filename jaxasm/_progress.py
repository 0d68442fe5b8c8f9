"""Elapsed time and ETA for progress lines (``pi2.run``, ``experiments._common.progress``)."""

from __future__ import annotations

import math


def format_duration(seconds: float) -> str:
    """``"4.2s"``, ``"3m07s"``, ``"2h05m"``; ``"?"`` for NaN/inf or negative input."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    if seconds < 60:
        return f"{seconds:.1f}s"
    minutes, secs = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes}m{secs:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


def eta_s(done: int, total: int, elapsed_s: float, first_s: float | None = None) -> float:
    """Seconds left after ``done`` of ``total`` items took ``elapsed_s`` seconds.

    With ``first_s`` (the time of the first item, which on JAX usually includes compiling)
    and ``done >= 2``, the rate comes from the items after the first, so the compile does not
    inflate the estimate. NaN when nothing is done yet; 0 when all is.
    """
    if done <= 0:
        return math.nan
    left = max(total - done, 0)
    if first_s is not None and done >= 2:
        return left * max(elapsed_s - first_s, 0.0) / (done - 1)
    return left * elapsed_s / done
