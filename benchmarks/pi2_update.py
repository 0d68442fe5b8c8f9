"""Time one PI² update (Table 4.1, Steps 2-5, simulation excluded) for a 12 x 25 DMP, 500 steps.

Run as ``python -m benchmarks.pi2_update [--quick] [--json PATH]``. The costs and noise are random
arrays (the update does not look at where they came from); compilation is excluded. Target on a
2-core CPU: under 10 ms at K = 1000. The rank-one projections mean the largest intermediate is
[T, D, B] (Step 3) or [T, B(B+1)/2] (the control cost's quadratic forms), never K x T x (D B)^2.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._timing import machine_info, time_call, write_json
from jaxasm import pi2
from jaxasm.dmp import DMPConfig, DMPParams

N_DIMS, N_BASIS, N_STEPS, DT = 12, 25, 500, 0.002
DEFAULT_JSON = "benchmarks/results/pi2_update.json"


def setup(k: int, control_cost: float):
    """(update function of (eps, costs), eps [K, 12, 25], costs [K, 500]) on random inputs."""
    cfg = pi2.PI2Config(
        DMPConfig(N_DIMS, n_basis=N_BASIS),
        N_STEPS,
        DT,
        n_rollouts=k,
        noise_std=(1.0,) * N_DIMS,
        control_cost=control_cost,
    )
    rng = np.random.default_rng(0)
    params = DMPParams(
        jnp.asarray(rng.normal(size=(N_DIMS, N_BASIS)), jnp.float32),
        jnp.zeros(N_DIMS),
        jnp.ones(N_DIMS),
        jnp.asarray(1.0),
    )
    state = pi2.init(cfg, params)
    eps = jnp.asarray(rng.normal(size=(k, N_DIMS, N_BASIS)), jnp.float32)
    costs = jnp.asarray(rng.exponential(size=(k, N_STEPS)), jnp.float32)

    def run(eps, costs):
        return pi2.update(cfg, state, eps, costs).params.weights

    return run, eps, costs


def bench(k: int, control_cost: float, repeats: int) -> tuple[float, float]:
    """Median seconds of one update at K rollouts: called as ``pi2.update`` (one dispatch from
    Python, the ``PI2Info`` diagnostics computed too) and inside a jitted program that keeps
    only the new weights (as ``pi2.learner`` runs it)."""
    run, eps, costs = setup(k, control_cost)
    eager = time_call(run, eps, costs, repeats=repeats, warmup=2)
    return eager, time_call(jax.jit(run), eps, costs, repeats=repeats, warmup=2)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no K = 10000")
    parser.add_argument("--json", default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    repeats = 5 if args.quick else 15
    ks = (1000,) if args.quick else (1000, 10000)
    rows = []
    for k in ks:
        for r in (0.0, 1e-3):
            seconds, in_jit = bench(k, r, repeats)
            rows.append({"K": k, "control_cost": r, "seconds": seconds, "in_jit_seconds": in_jit})
            print(
                f"PI2 update K={k:6d} R={r:g}: {seconds * 1e3:8.2f} ms, in a jitted program "
                f"{in_jit * 1e3:8.2f} ms "
                f"({N_DIMS}x{N_BASIS} parameters, {N_STEPS} steps, jax on "
                f"{jax.devices()[0].platform})"
            )
    path = write_json(
        args.json,
        {
            "benchmark": "pi2_update",
            "machine": machine_info(),
            "settings": {
                "n_dims": N_DIMS,
                "n_basis": N_BASIS,
                "n_steps": N_STEPS,
                "repeats": repeats,
            },
            "rows": rows,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
