"""Helpers shared by tests (importable because pytest puts tests/ on sys.path)."""

import os
import socket
import subprocess
import sys
import tempfile
import time
from typing import NamedTuple

import numpy as np


def quat_matrix_np(q):
    """Rotation matrix of a unit quaternion [w, x, y, z] (float64 NumPy, Hamilton convention),
    an independent reference for the library's quaternion code."""
    w, x, y, z = np.asarray(q, np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# Tolerances keyed by dtype, for comparisons against float64 NumPy references.
RTOL = {np.dtype("float32"): 2e-4, np.dtype("float64"): 1e-9}


def min_jerk(start, goal, n, duration=1.0):
    """Minimum-jerk movement and its exact derivatives, each [n, d] (float64)."""
    start, goal = np.atleast_1d(start).astype(float), np.atleast_1d(goal).astype(float)
    t = np.linspace(0.0, 1.0, n)[:, None]
    amp = goal - start
    pos = start + amp * (10 * t**3 - 15 * t**4 + 6 * t**5)
    vel = amp * (30 * t**2 - 60 * t**3 + 30 * t**4) / duration
    acc = amp * (60 * t - 180 * t**2 + 120 * t**3) / duration**2
    return pos, vel, acc


def free_port() -> int:
    """A TCP port nobody listens on now (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ProcessResult(NamedTuple):
    """One spawned process: exit status (negative: killed by that signal), output, seconds."""

    returncode: int
    stdout: str
    stderr: str
    seconds: float


def launch_on_emulated_devices(
    script: str, n_devices: int, *, n_processes: int = 1, timeout: float = 900, args=()
) -> list[ProcessResult]:
    """Start ``n_processes`` fresh Pythons running ``script``, each seeing ``n_devices`` emulated
    CPU devices, and wait for all of them; never hangs.

    Process ``i`` gets ``sys.argv[1:] = [coordinator, n_processes, i, *args]`` (the coordinator
    ``127.0.0.1:<free port>``), to pass to ``jaxasm.distributed.initialize``. Every process still
    running ``timeout`` seconds after the start is killed (its result then has returncode -9 and
    whatever it printed). Results are in process order."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n_devices}"
    )
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONUNBUFFERED"] = "1"
    coordinator = f"127.0.0.1:{free_port()}"
    start = time.monotonic()
    procs, files = [], []
    try:
        for i in range(n_processes):
            out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
            files.append((out, err))
            argv = [sys.executable, "-c", script, coordinator, str(n_processes), str(i)]
            procs.append(
                subprocess.Popen(
                    [*argv, *map(str, args)], env=env, stdout=out, stderr=err, text=True
                )
            )
        ended = [None] * n_processes
        while any(e is None for e in ended):
            for i, p in enumerate(procs):
                if ended[i] is None and p.poll() is not None:
                    ended[i] = time.monotonic() - start
            if time.monotonic() - start > timeout:
                break
            time.sleep(0.05)
    finally:
        for p in procs:  # whatever happened above, nothing outlives the call
            if p.poll() is None:
                p.kill()
            p.wait()
    results = []
    for i, (p, (out, err)) in enumerate(zip(procs, files)):
        out.seek(0)
        err.seek(0)
        seconds = ended[i] if ended[i] is not None else time.monotonic() - start
        results.append(ProcessResult(p.returncode, out.read(), err.read(), seconds))
        out.close()
        err.close()
    return results


def ok_line(result: ProcessResult) -> str:
    """Assert ``result`` exited 0 with a last stdout line starting with "OK"; return that line."""
    assert result.returncode == 0, (result.returncode, result.stderr[-3000:])
    # mujoco.mjx prints its optional-backend notices to stdout before the script's own line.
    lines = result.stdout.strip().splitlines()
    assert lines and lines[-1].startswith("OK"), result.stdout
    return lines[-1]


def run_on_emulated_devices(
    script: str, n_devices: int = 4, timeout: float = 900, *, n_processes: int = 1, args=()
):
    """Run ``script`` in a fresh Python whose JAX sees ``n_devices`` emulated CPU devices (the
    device count is fixed when JAX starts, so it needs its own process). Asserts a zero exit
    status and that the script's last line starts with "OK"; returns that line.

    With ``n_processes > 1`` the script runs in that many processes of ``n_devices`` devices each
    (``launch_on_emulated_devices``: the script calls ``jaxasm.distributed.initialize`` with
    ``sys.argv[1:4]``), every one must succeed, and the list of their OK lines is returned."""
    results = launch_on_emulated_devices(
        script, n_devices, n_processes=n_processes, timeout=timeout, args=args
    )
    for r in results:
        if r.returncode == -9 and r.seconds >= timeout:
            raise AssertionError(
                f"timed out after {timeout} s: {r.stdout[-2000:]}{r.stderr[-2000:]}"
            )
    lines = [ok_line(r) for r in results]
    return lines[0] if n_processes == 1 else lines
