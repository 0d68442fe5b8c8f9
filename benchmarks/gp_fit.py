"""GP task-error fit (hyperparameter optimisation) and prediction: jaxasm.gp against scikit-learn.

Run as ``python -m benchmarks.gp_fit [--quick] [--sizes 150 600 1800] [--json PATH]``.

The thesis (Sec. 6.1.1) fits six independent GPs, one per pose-error component, on d = 7 joint
angles. Here the inputs are n configurations uniform in [-1, 1]^7 rad and the six targets smooth
functions of them (unit amplitude, noise std 0.05, the same data for both libraries). Per n:

* jaxasm: ``jaxasm.gp.fit(X, Y)`` for all six outputs as one vmapped program, float64
  (``jax_enable_x64``), with the default settings (one data-derived start per output, like
  scikit-learn's default of no optimiser restarts: ``fit_ratio``) and, as an extra row, with two
  random restarts (``fit_ratio_restarts``). The compile is excluded: a first call with
  ``max_iter=1`` compiles the same program (limits are traced), and every timed call waits for
  its result.
* scikit-learn: six ``GaussianProcessRegressor(ConstantKernel() * RBF(ones(7)) + WhiteKernel())``
  fits, one per output (its multi-output fit would share one kernel), default optimiser
  (L-BFGS-B, ``n_restarts_optimizer=0``), ``normalize_y=False`` (a zero-mean GP, as ours).
* prediction: mean and variance at 1000 query points for the six outputs, and jaxasm's
  real-time form (Sec. 6.1.1: one kernel row times alpha) for a single query point.

Both libraries run with BLAS limited to ``--blas-threads`` threads (default 1, through
threadpoolctl): on a small shared machine OpenBLAS threads inside XLA's and NumPy's own threads
oversubscribe the cores; measured on 2 cores under load, scikit-learn's n = 600 fit took 80 s with
2 BLAS threads and 22 s with 1, and a batched 600 x 600 Cholesky inside XLA 2 s against 0.03 s.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._timing import machine_info, time_call, write_json
from jaxasm.gp import (
    DEFAULT_RESTARTS,
    condition,
    fit,
    optimize_hyperparameters,
    predict,
    predict_mean_point,
)

D, M = 7, 6
SIZES = (150, 600, 1800)
QUICK_SIZES = (150, 600)
N_QUERY = 1000
NOISE = 0.05
TARGET_N, TARGET_RATIO = 600, 5.0
RESTARTS = 2  # the extra row: the data-derived start plus two random restarts
LML_TOL = 1e-3  # nats: "equal or better" allows this much below scikit-learn
DEFAULT_JSON = "benchmarks/results/gp_fit.json"


def make_data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """X [n, 7] uniform in [-1, 1]; Y [n, 6] = sin(X w_j + phi_j) + 0.3 cos(2 x_0 x_1) + noise."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (n, D))
    w = rng.normal(size=(M, D)) * np.linspace(0.3, 1.5, D)
    phase = rng.uniform(0.0, 2.0 * np.pi, M)
    f = np.sin(x @ w.T + phase) + 0.3 * np.cos(2.0 * x[:, :1] * x[:, 1:2])
    return x, f + NOISE * rng.normal(size=(n, M))


def blas_limit(threads: int | None):
    """Context limiting BLAS threads via threadpoolctl (a no-op without it or for ``None``).

    threadpoolctl only reaches libraries already loaded, and there are two OpenBLAS copies here:
    NumPy's, and SciPy's, which jaxlib's LAPACK kernels (potrf, trsm) and scikit-learn's
    ``scipy.linalg`` calls both use and which loads only with the first of them. Both are loaded
    first, so the limit holds for both libraries. (Before this, SciPy's copy kept 2 threads inside
    XLA's 2 intra-op threads: a batched 600 x 600 Cholesky took 0.6 s instead of 0.05 s.)
    """
    if threads is None:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        return contextlib.nullcontext()
    with contextlib.suppress(ImportError):
        import scipy.linalg  # noqa: F401
    jax.block_until_ready(jnp.linalg.cholesky(jnp.eye(2)))  # loads jaxlib's LAPACK backend
    return threadpool_limits(limits=threads, user_api="blas")


def bench_jaxasm(x, y, x_query, n_restarts, repeats):
    """Fit and predict with jaxasm; returns a dict of timings, likelihoods and diagnostics.

    The fit is optimize_hyperparameters + condition (what ``fit`` does); with ``repeats == 1``
    the first call after the compile is the measurement, otherwise the median of ``fit`` calls.
    """
    start = time.perf_counter()
    jax.block_until_ready(fit(x, y, n_restarts=n_restarts, max_iter=1))  # compiles everything
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    hp, info = optimize_hyperparameters(x, y, n_restarts=n_restarts)
    model = jax.block_until_ready(condition(x, y, hp))
    fit_s = time.perf_counter() - start
    if repeats > 1:
        fit_s = time_call(lambda: fit(x, y, n_restarts=n_restarts), repeats=repeats, warmup=0)
    predict_s = time_call(predict, model, x_query, repeats=5)
    axes = jax.tree.map(lambda _: 0, model)._replace(x_train=None)
    point = jax.jit(jax.vmap(predict_mean_point, in_axes=(axes, None)))
    point_s = time_call(point, model, jnp.asarray(x_query[0]), repeats=5, number=200)
    mean, var = predict(model, x_query)
    return {
        "fit_s": fit_s,
        "compile_and_first_call_s": compile_s,
        "predict_s": predict_s,
        "predict_point_us": 1e6 * point_s,
        "log_marginal_likelihood": np.asarray(model.log_marginal_likelihood).tolist(),
        "n_iter": np.asarray(info.n_iter).tolist(),
        "n_eval": np.asarray(info.n_eval).tolist(),
        "converged": np.asarray(info.converged).tolist(),
        "noise_variance": np.asarray(model.noise_variance).tolist(),
        "mean": np.asarray(mean),
        "var": np.asarray(var),
    }


def bench_sklearn(x, y, x_query):
    """Six single-output scikit-learn fits (timed once) and their predictions."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    regs = []
    start = time.perf_counter()
    for j in range(M):
        kernel = ConstantKernel(1.0) * RBF(np.ones(D)) + WhiteKernel(1.0)
        regs.append(GaussianProcessRegressor(kernel, normalize_y=False).fit(x, y[:, j]))
    fit_s = time.perf_counter() - start

    def predict_all():
        return [reg.predict(x_query, return_std=True) for reg in regs]

    predict_s = time_call(predict_all, repeats=3)
    out = predict_all()
    return {
        "fit_s": fit_s,
        "predict_s": predict_s,
        "log_marginal_likelihood": [float(reg.log_marginal_likelihood_value_) for reg in regs],
        "noise_variance": [float(reg.kernel_.k2.noise_level) for reg in regs],
        "kernels": [str(reg.kernel_) for reg in regs],
        "mean": np.stack([m for m, _ in out], axis=1),
        "var": np.stack([s**2 for _, s in out], axis=1),
    }


def run_size(n: int, repeats: int, with_sklearn: bool, restarts: bool = True) -> dict:
    x, y = make_data(n)
    x_query = np.random.default_rng(1).uniform(-1.0, 1.0, (N_QUERY, D))
    row = {"n": n, "d": D, "m": M}
    if hasattr(os, "getloadavg"):  # the machine may be shared: 1, 5, 15-minute load at the start
        row["load_average"] = list(os.getloadavg())
    sk = bench_sklearn(x, y, x_query) if with_sklearn else None
    one = bench_jaxasm(x, y, x_query, DEFAULT_RESTARTS, repeats)
    more = bench_jaxasm(x, y, x_query, RESTARTS, repeats) if restarts else None
    row["jaxasm"] = {k: v for k, v in one.items() if k not in ("mean", "var")}
    row["jaxasm"]["n_restarts"] = DEFAULT_RESTARTS
    if more is not None:
        row["jaxasm_restarts"] = {k: v for k, v in more.items() if k not in ("mean", "var")}
        row["jaxasm_restarts"]["n_restarts"] = RESTARTS
    if sk is not None:
        row["sklearn"] = {k: v for k, v in sk.items() if k not in ("mean", "var")}
        ours = np.asarray(one["log_marginal_likelihood"])
        theirs = np.asarray(sk["log_marginal_likelihood"])
        row["lml_minus_sklearn"] = (ours - theirs).tolist()
        row["equal_or_better_lml"] = bool(np.all(ours >= theirs - LML_TOL))
        row["fit_ratio"] = sk["fit_s"] / one["fit_s"]
        if more is not None:
            row["lml_restarts_minus_sklearn"] = (
                np.asarray(more["log_marginal_likelihood"]) - theirs
            ).tolist()
            row["fit_ratio_restarts"] = sk["fit_s"] / more["fit_s"]
        row["predict_ratio"] = sk["predict_s"] / one["predict_s"]
        # sklearn's std includes the WhiteKernel noise; ours is the latent variance
        row["max_abs_mean_difference"] = float(np.max(np.abs(one["mean"] - sk["mean"])))
    return row


def print_row(row: dict) -> None:
    n, ours, more = row["n"], row["jaxasm"], row.get("jaxasm_restarts")
    extra = f", {more['fit_s']:.2f} s ({1 + RESTARTS} starts)" if more else ""
    print(
        f"\nn = {n}: jaxasm fit {ours['fit_s']:.2f} s (default, 1 start){extra}; compile + "
        f"first call {ours['compile_and_first_call_s']:.1f} s; evaluations {ours['n_eval']}"
    )
    if "sklearn" in row:
        sk = row["sklearn"]
        extra = f" ({1 + RESTARTS} starts: {row['fit_ratio_restarts']:.1f}x)" if more else ""
        print(
            f"  scikit-learn six fits {sk['fit_s']:.2f} s -> ratio {row['fit_ratio']:.1f}x{extra}"
        )
        print("  log marginal likelihood per output (jaxasm | scikit-learn):")
        for a, b in zip(ours["log_marginal_likelihood"], sk["log_marginal_likelihood"]):
            print(f"    {a:12.4f} | {b:12.4f}   diff {a - b:+.2e}")
        ours_ms, sk_ms = 1e3 * ours["predict_s"], 1e3 * sk["predict_s"]
        print(
            f"  predict {N_QUERY} points x 6 outputs: jaxasm {ours_ms:.1f} ms, "
            f"scikit-learn {sk_ms:.1f} ms ({row['predict_ratio']:.1f}x)"
        )
    print(f"  real-time single point, 6 outputs: {ours['predict_point_us']:.0f} us")


def _x64():
    """Context with ``jax_enable_x64`` on (float64 fits), leaving the caller's setting after."""
    enable = getattr(jax, "enable_x64", None)
    if enable is None:  # older/newer jax: the experimental spelling
        from jax.experimental import enable_x64 as enable
    return enable(True)


def float64_matmul_rate(n: int | None = None) -> float:
    """Measured float64 matrix-product rate (flop/s) of the default device: the floor's peak.

    ``n`` defaults to 4096 on an accelerator and 1024 on a CPU (seconds, not minutes).
    """
    n = n or (1024 if jax.default_backend() == "cpu" else 4096)
    a = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)), jnp.float64)
    mm = jax.jit(lambda a: jnp.dot(a, a, precision=jax.lax.Precision.HIGHEST))
    return 2 * n**3 / time_call(mm, a, repeats=5, warmup=2)


def linalg_flops_per_evaluation(n: int, m: int = M) -> float:
    """Flops of the dense linear algebra in one marginal-likelihood evaluation of m outputs.

    Per output: Cholesky n^3 / 3 plus K^-1 from the factor n^3 (LAPACK's potri count: triangular
    inverse and its Gram product, 2 n^3 / 3; jaxasm's GEMM-based form does about twice that), plus
    the two triangular solves for alpha (2 n^2). The kernel matrix and gradient contractions
    (O(n^2 d)) are left out, so the floor is a lower bound.
    """
    return m * (n**3 / 3 + 2 * n**3 / 3 + 2 * n**2)


def gpu_rows(n: int = 1800, n_query: int = N_QUERY) -> list[dict]:
    """Rows for ``benchmarks.gpu``: the n-point, 6-output GP fit and prediction on the device.

    Fit: ``jaxasm.gp.fit`` with ``n_restarts=0`` (as the CPU comparison), float64, compile
    excluded. Floor: the loop steps the vmapped L-BFGS ran (its slowest output's evaluation
    count, plus one for ``condition``) times :func:`linalg_flops_per_evaluation` over the
    measured float64 matrix-product rate; ``vs_floor`` is measured / floor. Predict: mean and
    variance at ``n_query`` points (floor: the [n*, n] kernel times alpha and L^-1 products,
    2 m n* n (n + 1) flops). scikit-learn is not needed here.
    """
    with _x64():
        rate = float64_matmul_rate()
        x, y = make_data(n)
        x_query = np.random.default_rng(1).uniform(-1.0, 1.0, (n_query, D))
        res = bench_jaxasm(x, y, x_query, 0, repeats=1)
        steps = int(np.max(res["n_eval"])) + 1
        fit_floor = steps * linalg_flops_per_evaluation(n) / rate
        predict_floor = 2 * M * n_query * n * (n + 1) / rate
        common = {"n": n, "d": D, "m": M, "fp64_flop_per_s": rate}
        return [
            {
                "what": f"GP fit (n={n}, d={D}, {M} outputs, f64)",
                "batch": n,
                "seconds": res["fit_s"],
                "per_s": steps / res["fit_s"],  # vmapped L-BFGS evaluations per second
                "floor_s": fit_floor,
                "vs_floor": res["fit_s"] / fit_floor,
                "compile_s": res["compile_and_first_call_s"],
                "loop_steps": steps,
                "n_iter": res["n_iter"],
                "log_marginal_likelihood": res["log_marginal_likelihood"],
                **common,
            },
            {
                "what": f"GP predict mean+var ({n_query} pts, {M} outputs)",
                "batch": n_query,
                "seconds": res["predict_s"],
                "per_s": n_query / res["predict_s"],
                "floor_s": predict_floor,
                "vs_floor": res["predict_s"] / predict_floor,
                "predict_point_us": res["predict_point_us"],
                **common,
            },
        ]


def main(argv=None) -> int:
    """Run the benchmark, print the table and the target check, write the JSON."""
    with _x64():
        return _main(argv)


def _main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"sizes {QUICK_SIZES}, 1 repeat")
    parser.add_argument("--sizes", type=int, nargs="+", help="override the training-set sizes")
    parser.add_argument("--blas-threads", type=int, default=1, help="BLAS threads (default 1)")
    parser.add_argument("--no-sklearn", action="store_true", help="time jaxasm only")
    parser.add_argument(
        "--no-restarts", action="store_true", help=f"skip the {1 + RESTARTS}-start jaxasm row"
    )
    parser.add_argument("--json", default=DEFAULT_JSON, help=f"output path ({DEFAULT_JSON})")
    args = parser.parse_args(argv)
    sizes = tuple(args.sizes) if args.sizes else (QUICK_SIZES if args.quick else SIZES)
    with_sklearn = not args.no_sklearn
    if with_sklearn:
        try:
            import sklearn  # noqa: F401
        except ImportError:
            print("scikit-learn not installed: timing jaxasm only")
            with_sklearn = False

    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(
        f"GP fit, d = {D}, {M} outputs; jax {jax.__version__} on {jax.devices()[0]}, "
        f"float64; BLAS threads {args.blas_threads}; load average {load}"
    )
    rows = []
    with blas_limit(args.blas_threads):
        for n in sizes:
            repeats = 1 if args.quick or n > 1000 else 3
            rows.append(run_size(n, repeats, with_sklearn, not args.no_restarts))
            print_row(rows[-1])

    target = next((r for r in rows if r["n"] == TARGET_N and "fit_ratio" in r), None)
    summary = {
        "target": f">= {TARGET_RATIO}x scikit-learn at n = {TARGET_N}, LML >= its - {LML_TOL}"
    }
    if target is not None:
        met = target["fit_ratio"] >= TARGET_RATIO and target["equal_or_better_lml"]
        summary.update(
            fit_ratio=target["fit_ratio"],
            fit_ratio_restarts=target.get("fit_ratio_restarts"),
            equal_or_better_lml=target["equal_or_better_lml"],
            meets_target=met,
        )
        verdict = "met" if met else "NOT met"
        print(
            f"\nn = {TARGET_N}: {target['fit_ratio']:.1f}x scikit-learn (target >= "
            f"{TARGET_RATIO}x at equal or better likelihood: {verdict})"
        )
    result = {
        "benchmark": "gp_fit",
        "machine": machine_info(),
        "peer_versions": {"scikit-learn": importlib.metadata.version("scikit-learn")}
        if with_sklearn
        else {},
        "settings": {
            "d": D,
            "m": M,
            "sizes": sizes,
            "n_query": N_QUERY,
            "noise_std": NOISE,
            "blas_threads": args.blas_threads,
            "quick": args.quick,
            "dtype": "float64",
            "statistic": "median seconds per call (scikit-learn fits: one run)",
            "lml_tolerance": LML_TOL,
            "load_average_start": load,
            "load_average_end": os.getloadavg() if load is not None else None,
        },
        "rows": rows,
        "summary": summary,
    }
    print(f"wrote {write_json(args.json, result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
