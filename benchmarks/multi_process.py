"""Multi-process PI² (``jaxasm.distributed``): one update over processes x devices, K = 10^3..10^6.

The same command runs on every process (one per GPU, or one per host), e.g.::

    srun --ntasks-per-node=8 --gpus-per-task=1 python -m benchmarks.multi_process --task pool \\
        --k 10000 80000 640000                          # SLURM: coordinator etc. detected
    mpirun -np 8 python -m benchmarks.multi_process --task pool --k 10000 80000
    python -m benchmarks.multi_process --coordinator host0:12355 --num-processes 2 \\
        --process-id 0 ...                              # by hand, and --process-id 1 on the other
    python -m benchmarks.multi_process --spawn 2 --cpu-devices 2 --task viapoint \\
        --k 1000 10000 100000                           # this CPU: spawns 2 local processes

For every K it builds ``pi2.learner(mesh=pi2.rollout_mesh())`` over all devices of all processes,
compiles it ahead of time, meets the other processes at a barrier, and times ``--repeats``
updates (median; compilation excluded). Tasks: ``viapoint`` (the 2-D via-point task of
``experiments/pi2_viapoint.py``: plain DMP rollouts, 101 steps) and ``pool`` (the library's full
pool stroke, ``pool.default_config()``: MJX rollouts of 600 steps, noiseless rollout in the
batch; ``--pool-steps`` shortens it for a CPU check).

Checks (exit status 1 if one fails): every process holds bit-identical new weights; for
K <= ``--check-k`` they equal a one-device update that each process computes alone, within
1e-5 of the largest weight (float32 sums over the rollouts in another order).

Collectives: the compiled update's HLO lists its collective operations (kind, count, bytes, and
how many sit inside a while loop, which run once per iteration: MJX's constraint solver is a
vmapped ``while_loop`` whose condition becomes a one-byte all-reduce over the split batch);
the script then times, on this run's transport (gloo on CPU, NCCL on GPU), one all-reduce of
the update's total all-reduce payload and one of 4 bytes, over the same mesh, with arrays that
each process builds from its own local data (``jax.make_array_from_process_local_data``).

A CPU run checks correctness only: emulated devices share two cores, and gloo over loopback says
nothing about NCCL. Process 0 writes the JSON.
"""

from __future__ import annotations

from jaxasm.sim.xla_flags import enable_mjx_cpu_flags

enable_mjx_cpu_flags()  # before JAX creates its CPU backend

import argparse  # noqa: E402
import os  # noqa: E402
import re  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

DEFAULT_JSON = "benchmarks/results/multi_process.json"
COLLECTIVES = ("all-reduce", "all-gather", "reduce-scatter", "collective-permute", "all-to-all")
_BYTES = {"f64": 8, "s64": 8, "u64": 8, "f32": 4, "s32": 4, "u32": 4, "bf16": 2, "f16": 2}
_BYTES.update({"s16": 2, "u16": 2, "s8": 1, "u8": 1, "pred": 1})
TOLERANCE = 1e-5  # of the largest weight: multi-process vs one device


def log(msg: str) -> None:
    print(f"[multi_process] {msg}", file=sys.stderr, flush=True)


def _computations(hlo: str) -> dict[str, list[str]]:
    """``{computation name: its instruction lines}`` of an HLO module's text."""
    comps, current = {}, None
    header = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$")
    for line in hlo.splitlines():
        m = None if line.startswith(" ") else header.match(line)
        if m:
            current = m.group(1)
            comps[current] = []
        elif current is not None:
            comps[current].append(line)
    return comps


def collectives_of(hlo: str) -> dict:
    """``{kind: {"count", "bytes", "in_loop"}}`` of the collective ops in an HLO module's text.

    ``in_loop`` counts those inside a while loop (body or condition, directly or through calls):
    they run once per iteration, e.g. the all-reduce of a vmapped ``while_loop``'s condition
    (MJX's constraint solver) over a batch split across devices.
    """
    comps = _computations(hlo)
    calls = {
        name: set(re.findall(r"(?:calls|to_apply|body|condition)=%?([\w.\-]+)", "\n".join(lines)))
        | set(
            re.findall(
                r"%([\w.\-]+)",
                " ".join(re.findall(r"branch_computations=\{[^}]*\}", "\n".join(lines))),
            )
        )
        for name, lines in comps.items()
    }
    loops = set()
    for lines in comps.values():
        for line in lines:
            loops.update(re.findall(r"(?:body|condition)=%?([\w.\-]+)", line))
    inside, stack = set(), list(loops)
    while stack:
        c = stack.pop()
        if c not in inside:
            inside.add(c)
            stack.extend(calls.get(c, ()))
    out = {}
    op = re.compile(r"=\s*(.*?)\s(" + "|".join(COLLECTIVES) + r")(-start)?\(")
    for name, lines in comps.items():
        for line in lines:
            m = op.search(line)
            if not m:
                continue
            nbytes = 0
            for dtype, dims in re.findall(r"(\w+)\[([\d,]*)\]", m.group(1)):
                size = int(np.prod([int(d) for d in dims.split(",") if d])) if dims else 1
                nbytes += size * _BYTES.get(dtype, 4)
            entry = out.setdefault(m.group(2), {"count": 0, "bytes": 0, "in_loop": 0})
            entry["count"] += 1
            entry["bytes"] += nbytes
            entry["in_loop"] += name in inside
    return out


def viapoint_task(k: int):
    """``(config, rollouts, params, noiseless)`` of the via-point task at K = k."""
    import jax.numpy as jnp

    from experiments import pi2_viapoint as vp
    from jaxasm import dmp, geometry, pi2

    cfg = dmp.DMPConfig(2, n_basis=10)
    t = np.linspace(0.0, 1.0, vp.N_STEPS)[:, None]
    params = dmp.fit(cfg, np.ones(2) * geometry.min_jerk(t), vp.DT)
    config = pi2.PI2Config(
        cfg, vp.N_STEPS, vp.DT, n_rollouts=k, noise_std=(1.0, 1.0), control_cost=1e-2
    )
    t_via = int(round(vp.T_VIA / vp.DT))

    def rollouts(noisy):
        traj = dmp.rollout_batch(cfg, noisy, vp.N_STEPS, vp.DT)
        c = vp.ACC_WEIGHT * jnp.sum(traj.acc**2, axis=-1)
        miss = jnp.sum((traj.pos[:, t_via] - vp.VIA[None]) ** 2, axis=-1)
        return c.at[:, t_via].add(vp.VIA_WEIGHT * miss), jnp.all(jnp.isfinite(traj.pos), (1, 2))

    return config, rollouts, params, False


def pool_task(k: int, n_steps: int | None):
    """Same for the pool stroke (``pool.learner``'s rollouts: noiseless rollout in the batch)."""
    from jaxasm.sim import tasks
    from jaxasm.sim.tasks import pool

    task = tasks.load("pool") if n_steps is None else tasks.load("pool", n_steps=n_steps)
    config = pool.pi2_config(task.config, k)
    rollouts = tasks.pi2_rollouts(task, aux=pool.learner_aux)
    return config, rollouts, task.demonstration(task.model).params, True


def allreduce_seconds(mesh, n_bytes: int, repeats: int) -> float:
    """Median seconds of one float32 all-reduce of ``n_bytes`` over ``mesh``; each process
    builds its rows from local data only."""
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from benchmarks._timing import time_call

    n = max(1, n_bytes // 4)
    axis = mesh.axis_names[0]
    local = np.ones((jax.local_device_count(), n), np.float32)
    x = jax.make_array_from_process_local_data(NamedSharding(mesh, P(axis)), local)
    fn = jax.jit(
        jax.shard_map(
            lambda a: jax.lax.psum(a, axis), mesh=mesh, in_specs=P(axis), out_specs=P(axis)
        )
    )
    return time_call(fn, x, repeats=repeats, warmup=2)


def run(args) -> int:
    from jaxasm import distributed

    info = distributed.initialize(
        args.coordinator,
        args.num_processes,
        args.process_id,
        initialization_timeout=args.timeout,
        heartbeat_timeout_seconds=args.heartbeat,
    )
    import jax

    from benchmarks._timing import machine_info, time_call, write_json
    from jaxasm import pi2

    me = info.process_index
    mesh = pi2.rollout_mesh()
    log(
        f"process {me}/{info.process_count}: {info.local_device_count} local of "
        f"{info.device_count} devices ({jax.default_backend()})"
    )
    rows, checks, ok = [], [], True
    key = jax.random.key(args.seed)
    options = {"xla_backend_optimization_level": 0} if args.opt0 else None
    for k in args.k:
        if args.task == "viapoint":
            config, rollouts, params, noiseless = viapoint_task(k)
        else:
            config, rollouts, params, noiseless = pool_task(k, args.pool_steps)
        learner = pi2.learner(config, rollouts, mesh=mesh, noiseless=noiseless)
        state = learner.init(params)
        t0 = time.perf_counter()
        compiled = learner.update.lower(state, key).compile(options)
        compile_s = time.perf_counter() - t0
        found = collectives_of(compiled.as_text())
        distributed.barrier(f"compiled {k}", timeout_seconds=args.timeout)
        new, upd = compiled(state, key)
        weights = np.asarray(new.params.weights)
        row = {
            "task": args.task,
            "batch": k,
            "processes": info.process_count,
            "devices": info.device_count,
            "compile_s": compile_s,
            "collectives": found,
            "n_valid": int(upd.n_valid),
        }
        if args.repeats:
            row["seconds"] = time_call(compiled, state, key, repeats=args.repeats, warmup=0)
            row["per_s"] = k / row["seconds"]
        total = sum(e["bytes"] for kind, e in found.items() if kind == "all-reduce")
        # (in-loop ones included: their payload is tiny, their count per update is the loop's)
        row["all_reduce_bytes"] = total
        if args.repeats and info.device_count > 1:
            row["all_reduce_payload_s"] = allreduce_seconds(mesh, total, args.repeats)
            row["all_reduce_4_bytes_s"] = allreduce_seconds(mesh, 4, args.repeats)
        # Every process holds the same policy, bit for bit.
        everyone = distributed.gather(
            jax.make_array_from_process_local_data(
                jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(mesh.axis_names[0])),
                np.repeat(weights[None], info.local_device_count, 0),
            )
        )
        same = bool(np.all(everyone == weights[None]))
        check = {"what": f"{args.task} K = {k}: identical on every process", "equal": same}
        checks.append(check)
        ok &= same
        if k <= args.check_k:
            one = pi2.learner(config, rollouts, noiseless=noiseless)
            ref = np.asarray(one.update(state, key)[0].params.weights)
            diff = float(np.abs(weights - ref).max())
            tol = TOLERANCE * max(1.0, float(np.abs(ref).max()))
            checks.append(
                {
                    "what": f"{args.task} K = {k}: {info.device_count} devices vs 1",
                    "max_abs_weight_diff": diff,
                    "tolerance": tol,
                    "max_abs_weight_change": float(np.abs(ref - np.asarray(params.weights)).max()),
                    "equal": diff <= tol,
                }
            )
            ok &= diff <= tol
        rows.append(row)
        log(f"K = {k}: {row.get('seconds', float('nan')):.4f} s, collectives {found}")
    if me == 0:
        report = {
            "benchmark": "multi_process",
            "machine": machine_info(),
            "command": "python -m benchmarks.multi_process " + " ".join(args.argv),
            "rows": rows,
            "checks": checks,
        }
        write_json(args.json, report)
        for c in checks:
            log(f"{c['what']}: equal {c['equal']} {c.get('max_abs_weight_diff', '')}")
    distributed.barrier("done", timeout_seconds=args.timeout)
    return 0 if ok else 1


def spawn(args, argv) -> int:
    """Run this script in ``--spawn`` local processes with ``--cpu-devices`` CPU devices each."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.cpu_devices}"
    )
    rest = []
    skip = False
    for a in argv:  # drop --spawn N / --cpu-devices N; the children get explicit coordinates
        if skip:
            skip = False
            continue
        if a in ("--spawn", "--cpu-devices"):
            skip = True
            continue
        rest.append(a)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "benchmarks.multi_process",
                *rest,
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                str(args.spawn),
                "--process-id",
                str(i),
            ],
            env=env,
        )
        for i in range(args.spawn)
    ]
    deadline = time.monotonic() + args.spawn_timeout
    try:
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                log(f"killing process {p.pid} (past --spawn-timeout)")
                p.kill()
            p.wait()
    codes = [p.returncode for p in procs]
    log(f"exit codes {codes}")
    return 0 if all(c == 0 for c in codes) else 1


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=("viapoint", "pool"), default="viapoint")
    parser.add_argument("--k", type=int, nargs="+", default=[1000, 10_000, 100_000])
    parser.add_argument("--pool-steps", type=int, default=None, help="shorter pool episodes")
    parser.add_argument("--repeats", type=int, default=3, help="0: compile and check only")
    parser.add_argument("--check-k", type=int, default=10_000, help="largest K checked vs 1 device")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--opt0", action="store_true", help="XLA backend optimisation level 0")
    parser.add_argument("--coordinator", default=None, help="host:port of process 0")
    parser.add_argument("--num-processes", type=int, default=None)
    parser.add_argument("--process-id", type=int, default=None)
    parser.add_argument("--timeout", type=int, default=600, help="start-up and barrier seconds")
    parser.add_argument("--heartbeat", type=int, default=100, help="seconds until a peer is dead")
    parser.add_argument("--spawn", type=int, default=0, help="start this many local processes")
    parser.add_argument("--cpu-devices", type=int, default=1, help="CPU devices per process")
    parser.add_argument("--spawn-timeout", type=int, default=3600)
    parser.add_argument("--json", default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    args.argv = argv
    if any(k < 2 for k in args.k):
        parser.error("--k must be at least 2")
    if args.spawn:
        return spawn(args, argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
