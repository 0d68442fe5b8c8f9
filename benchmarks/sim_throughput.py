"""Env-steps per second of every scene: MJX (jit + vmap) against native MuJoCo, in one run.

Run as ``python -m benchmarks.sim_throughput [--quick] [--json PATH] [--flag-check]``.

For each scene of ``jaxasm.sim.SCENES`` and each batch size (1, 64, 1024):

* MJX: ``jax.jit(jax.vmap(scan of K mjx.step))`` from the ``home`` keyframe, with a constant
  control that holds the arm against gravity (the bias torque at home), compiled once with
  ``.lower().compile()`` and warmed up with the real carry (feeding a jitted step's output back in
  can otherwise trigger a second compile for weak types); ``mjx_steps_per_s = B K / time``.
* MuJoCo: the same model, initial state and control, ``mujoco.rollout`` over B initial states with
  one MjData per CPU thread (batch 1: a plain ``mj_step`` loop); ``mujoco_steps_per_s``.

``--flag-check`` also measures, in subprocesses, what ``--xla_cpu_use_fusion_emitters=false``
does: the box scene at batch 1 and 64 (one step per call) with the fusion emitters forced on
(XLA's default) and off, both with the scheduler flag of ``jaxasm.sim.xla_flags`` (without it
batched MJX can hang), and the pure-JAX DMP ``rollout_batch`` at batch 10,000 with and without
the flags (see ``jaxasm/sim/xla_flags.py`` for the measured hang rates).

Timings exclude compilation; MJX results are waited for (``block_until_ready``). The CPU is
shared with other work on this machine: read the numbers as order-of-magnitude.
Writes ``benchmarks/results/sim_throughput.json``: ``results[scene][batch]`` holds
``mjx_steps_per_s``, ``mujoco_steps_per_s`` and the compile time; machine info alongside.
Machine-readable output goes to the JSON file only (MJX prints a warp notice on stdout).
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

FLAG_IN_EFFECT = enable_mjx_cpu_flags()  # before JAX creates its CPU backend

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx, rollout  # noqa: E402

from benchmarks._timing import machine_info, time_call, write_json  # noqa: E402
from jaxasm import sim  # noqa: E402

BATCHES = (1, 64, 1024)
DEFAULT_JSON = "benchmarks/results/sim_throughput.json"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def hold_ctrl(spec, mj_model) -> np.ndarray:
    """Keyframe ctrl with the arm motors set to the gravity/bias torque at home (constant)."""
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    mujoco.mj_forward(mj_model, d)
    ctrl = mj_model.key_ctrl[spec.home_key].copy()
    if spec.has_arm:
        ctrl[list(spec.arm_act)] = d.qfrc_bias[list(spec.arm_dof)]
        ctrl[list(spec.finger_act)] = d.qfrc_bias[list(spec.finger_dof)]
    return ctrl


def steps_per_call(batch: int) -> int:
    return 20 if batch <= 64 else 5


def bench_mjx(spec, mj_model, batch: int, repeats: int, steps: int | None = None) -> dict:
    """MJX env-steps/s at ``batch`` (compile excluded)."""
    model = mjx.put_model(mj_model)
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    d.ctrl[:] = hold_ctrl(spec, mj_model)
    mujoco.mj_forward(mj_model, d)
    data = mjx.put_data(mj_model, d)
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), data)
    k = steps_per_call(batch) if steps is None else steps

    def run(model, data):
        def one(d):
            def body(d, _):
                return sim.step(
                    spec, model, sim.SimState(d, jnp.zeros((), bool)), d.ctrl
                ).data, None

            return jax.lax.scan(body, d, None, length=k)[0]

        return jax.vmap(one)(data)

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(model, data).compile()
    compile_s = time.perf_counter() - t0
    carry = compiled(model, data)  # warm-up with the real carry
    jax.block_until_ready(carry)
    seconds = time_call(compiled, model, carry, repeats=repeats, warmup=0)
    finite = bool(np.isfinite(np.asarray(carry.qpos)).all())
    return {
        "mjx_steps_per_s": batch * k / seconds,
        "mjx_seconds_per_call": seconds,
        "mjx_steps_per_call": k,
        "mjx_compile_s": compile_s,
        "mjx_finite": finite,
    }


def bench_mujoco(spec, mj_model, batch: int, repeats: int) -> dict:
    """Native MuJoCo env-steps/s at ``batch``: rollout over the CPU threads (batch 1: mj_step)."""
    d = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
    ctrl = hold_ctrl(spec, mj_model)
    d.ctrl[:] = ctrl
    if batch == 1:
        n = 2000

        def loop():
            mujoco.mj_resetDataKeyframe(mj_model, d, spec.home_key)
            d.ctrl[:] = ctrl
            for _ in range(n):
                mujoco.mj_step(mj_model, d)

        seconds = time_call(loop, repeats=repeats)
        return {"mujoco_steps_per_s": n / seconds, "mujoco_threads": 1}
    nthread = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    nstep = 200 if batch <= 64 else 50
    spec_full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(mj_model, spec_full))
    mujoco.mj_getState(mj_model, d, state0, spec_full)
    states = np.tile(state0, (batch, 1))
    controls = np.tile(ctrl, (batch, nstep, 1))
    datas = [mujoco.MjData(mj_model) for _ in range(nthread)]

    def call():
        rollout.rollout(mj_model, datas, states, controls)

    seconds = time_call(call, repeats=repeats)
    return {"mujoco_steps_per_s": batch * nstep / seconds, "mujoco_threads": nthread}


_FLAG_CHILD = """
import sys, time, json
from jaxasm.sim.xla_flags import enable_mjx_cpu_flags
enable_mjx_cpu_flags()
import jax, os
from benchmarks.sim_throughput import bench_mjx
from jaxasm import sim
spec, m = sim.load_scene(sys.argv[1])
out = {}
for b in map(int, sys.argv[2].split(",")):
    out[b] = bench_mjx(spec, m, b, repeats=1, steps=1)
print(json.dumps({"xla_flags": os.environ.get("XLA_FLAGS"), "results": out}), file=sys.stderr)
"""

_DMP_CHILD = """
import sys, json, os
if sys.argv[1] == "flag":
    from jaxasm.sim.xla_flags import enable_mjx_cpu_flags
    enable_mjx_cpu_flags()
import jax, jax.numpy as jnp, numpy as np
from benchmarks._timing import time_call
from jaxasm.dmp import DMPConfig, DMPParams, rollout_batch
cfg, b = DMPConfig(7), 10000
rng = np.random.default_rng(0)
p = DMPParams(jnp.asarray(rng.normal(size=(b, 7, 25)), jnp.float32), jnp.zeros((b, 7)),
              jnp.ones((b, 7)), jnp.asarray(1.0))
f = lambda: rollout_batch(cfg, p, 500, 1.0 / 499, positions_only=True)
s = time_call(f, repeats=5, warmup=1)
print(json.dumps({"xla_flags": os.environ.get("XLA_FLAGS", ""), "seconds": s,
                  "rollouts_per_s": b / s}), file=sys.stderr)
"""


def _child(code: str, args: list[str], xla_flags: str | None, timeout: float) -> dict:
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code, *args],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {"timed_out_after_s": timeout}
    for line in reversed(proc.stderr.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return {"error": proc.stderr[-2000:]}


def flag_check(scene: str, batches: list[int], timeout: float) -> dict:
    """MJX with the flag forced to XLA's default (true) vs false; DMP rollouts with and without."""
    batch_arg = ",".join(map(str, batches))
    out = {"scene": scene}
    log(f"flag check: MJX {scene} batch {batch_arg}, fusion emitters ON (XLA default)")
    out["mjx_default_xla"] = _child(
        _FLAG_CHILD, [scene, batch_arg], "--xla_cpu_use_fusion_emitters=true", timeout
    )
    log(f"flag check: MJX {scene} batch {batch_arg}, fusion emitters OFF (our flag)")
    out["mjx_flag"] = _child(_FLAG_CHILD, [scene, batch_arg], None, timeout)
    log("flag check: DMP rollout_batch at batch 10000, without and with the flag")
    out["dmp_default_xla"] = _child(_DMP_CHILD, ["noflag"], None, timeout)
    out["dmp_flag"] = _child(_DMP_CHILD, ["flag"], None, timeout)
    return out


def data_bytes_per_env(mj_model) -> int:
    """Bytes of one environment's ``mjx.Data`` (every leaf), the state a step reads and writes."""
    data = mjx.make_data(mj_model)
    return sum(x.nbytes for x in jax.tree.leaves(data) if hasattr(x, "nbytes"))


def gpu_rows(bandwidth: float, scenes=("pool", "box"), batches=(1024, 4096, 16384)) -> list[dict]:
    """Rows for ``benchmarks.gpu``: MJX env-steps/s on the accelerator, native MuJoCo alongside.

    Floor: one ``mjx.Data`` per environment read and written once per step over the measured
    memory bandwidth (a lower bound on the memory traffic of any step that keeps the state in
    device memory; the contact and constraint work on top of it is what the ratio shows).
    Native MuJoCo runs ``mujoco.rollout`` over the host's CPU threads at the same batch.
    """
    rows = []
    for scene in scenes:
        spec, mj_model = sim.load_scene(scene)
        per_env = data_bytes_per_env(mj_model)
        for batch in batches:
            log(f"gpu: MJX {scene} batch {batch}")
            r = bench_mjx(spec, mj_model, batch, repeats=3, steps=20)
            m = bench_mujoco(spec, mj_model, batch, repeats=1)
            seconds = r["mjx_seconds_per_call"] / r["mjx_steps_per_call"]
            floor = 2 * per_env * batch / bandwidth
            rows.append(
                {
                    "what": f"MJX {scene} env-steps",
                    "batch": batch,
                    "seconds": seconds,
                    "per_s": r["mjx_steps_per_s"],
                    "floor_s": floor,
                    "vs_floor": seconds / floor,
                    "compile_s": r["mjx_compile_s"],
                    "finite": r["mjx_finite"],
                    "data_bytes_per_env": per_env,
                    "mujoco_steps_per_s": m["mujoco_steps_per_s"],
                    "mujoco_threads": m["mujoco_threads"],
                    "mjx_over_mujoco": r["mjx_steps_per_s"] / m["mujoco_steps_per_s"],
                }
            )
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="batches 1 and 64 only")
    parser.add_argument("--json", default=DEFAULT_JSON)
    parser.add_argument("--scenes", nargs="*", default=list(sim.SCENES))
    parser.add_argument("--batches", type=int, nargs="*", default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--flag-check", action="store_true")
    parser.add_argument("--flag-timeout", type=float, default=900.0)
    args = parser.parse_args(argv)
    batches = args.batches or ((1, 64) if args.quick else BATCHES)
    log(f"XLA flag in effect: {FLAG_IN_EFFECT} (XLA_FLAGS={os.environ.get('XLA_FLAGS')!r})")
    results = {}
    report = {
        "benchmark": "sim_throughput",
        "machine": machine_info(),
        "batches": list(batches),
        "results": results,
    }
    for scene in args.scenes:
        spec, mj_model = sim.load_scene(scene)
        results[scene] = {}
        for batch in batches:
            row = bench_mjx(spec, mj_model, batch, args.repeats)
            row.update(bench_mujoco(spec, mj_model, batch, args.repeats))
            row["mjx_over_mujoco"] = row["mjx_steps_per_s"] / row["mujoco_steps_per_s"]
            results[scene][str(batch)] = row
            log(
                f"{scene:10s} batch {batch:5d}: MJX {row['mjx_steps_per_s']:10.0f} steps/s "
                f"(compile {row['mjx_compile_s']:.0f} s), MuJoCo {row['mujoco_steps_per_s']:10.0f}"
                f" steps/s ({row['mujoco_threads']} threads)"
            )
            write_json(args.json, report)  # partial results survive an interruption
    if args.flag_check:
        report["flag_check"] = flag_check("box", [1, 64], args.flag_timeout)
    path = write_json(args.json, report)
    log(f"wrote {path}")
    return report


if __name__ == "__main__":
    main()
