"""Movement recognition by DMP weight correlation on LASA handwriting (thesis Sec. 3.7, Fig. 3.9).

Every demonstration is fitted by a 2-D DMP, once with the BTS (Eq. 3.1) and once with the ATS
(Eq. 3.5); two demos are compared by the uncentred cosine of their concatenated weight vectors
[theta^{y1}, theta^{y2}]. Recognition is scored by leave-one-out nearest neighbour: a demo counts as
recognised when the other demo of highest weight correlation is of the same shape.

The thesis used 6 Graffiti letters x 6 instances drawn by one subject; we use LASA instead:
``--quick`` takes the first six letter shapes in alphabetical order (CShape, GShape, JShape,
LShape, NShape, PShape) with all 7 demos each, the full run all 26 single-pattern motions
(``Multi_Models_*`` are skipped: each mixes several patterns, so it is not one class). LASA demos
of one shape start at different points and all end at the origin.

    python -m experiments.dmp_recognition [--quick] [--out DIR]

writes ``DIR/dmp_recognition/metrics.json`` (``nn_accuracy`` is the ATS accuracy) and
``recognition_matrix.png`` (BTS | ATS, black = 1, white <= 0).
"""

from __future__ import annotations

import time

import jax
import numpy as np

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics
from jaxasm.data import lasa_shapes, load_lasa
from jaxasm.dmp import DMPConfig, fit, similarity_matrix

NAME = "dmp_recognition"
QUICK_SHAPES = ("CShape", "GShape", "JShape", "LShape", "NShape", "PShape")
N_BASIS = 25
N_SAMPLES = 250  # LASA has 1000 samples per demo; resampled to this (the shape is kept)
FORMULATIONS = ("bts", "ats")


def fit_batch(config: DMPConfig, positions: np.ndarray, dts: np.ndarray):
    """Fit one DMP per demo in a single vmapped call.

    Args:
        config: DMP settings (n_dims = 2).
        positions: [N, T, 2] demonstrations in metres (finite; checked here, not inside vmap).
        dts: [N] sampling intervals in seconds (> 0).

    Returns:
        batched ``DMPParams`` with weights [N, 2, n_basis].
    """
    if not (np.all(np.isfinite(positions)) and np.all(dts > 0)):
        raise ValueError("demonstrations must be finite with dt > 0")
    return jax.vmap(lambda y, dt: fit(config, y, dt))(positions, dts)


def nn_accuracy(sim: np.ndarray, labels: np.ndarray) -> tuple[float, np.ndarray]:
    """Leave-one-out nearest-neighbour accuracy under a similarity matrix.

    Args:
        sim: [N, N] similarities (the diagonal is ignored).
        labels: [N] integer class of each demo.

    Returns:
        (fraction of demos whose most similar other demo has the same label, [N] neighbour index).
    """
    s = np.array(sim, dtype=np.float64)
    np.fill_diagonal(s, -np.inf)
    nn = np.argmax(s, axis=1)
    return float(np.mean(labels[nn] == labels)), nn


def chance_accuracy(labels: np.ndarray) -> float:
    """Expected leave-one-out accuracy of a neighbour picked uniformly among the N - 1 others."""
    counts = np.bincount(labels)[labels]
    return float(np.mean((counts - 1) / (len(labels) - 1)))


def same_other_means(sim: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    """Mean similarity of pairs of distinct demos of the same shape, and of different shapes."""
    same = labels[:, None] == labels[None, :]
    off = ~np.eye(len(labels), dtype=bool)
    return float(sim[same & off].mean()), float(sim[~same].mean())


def plot(sims: dict, labels: np.ndarray, shapes: list[str], accuracies: dict):
    """Fig. 3.9: correlation matrices BTS | ATS, grey scale black = 1, white <= 0."""
    plt = pyplot()
    n = len(labels)
    size = 4.8 if n <= 60 else 7.0
    fig, axes = plt.subplots(1, 2, figsize=(2 * size + 1.2, size), constrained_layout=True)
    bounds = np.flatnonzero(np.diff(labels)) + 0.5
    centres = [np.flatnonzero(labels == k).mean() for k in range(len(shapes))]
    for ax, form in zip(axes, FORMULATIONS, strict=True):
        im = ax.imshow(
            np.clip(sims[form], 0.0, 1.0),
            cmap="gray_r",
            vmin=0.0,
            vmax=1.0,
            interpolation="nearest",
        )
        for b in bounds:
            ax.axhline(b, color="tab:red", lw=0.4, alpha=0.6)
            ax.axvline(b, color="tab:red", lw=0.4, alpha=0.6)
        fontsize = 8 if len(shapes) <= 10 else 5
        ax.set_xticks(centres, shapes, rotation=90, fontsize=fontsize)
        ax.set_yticks(centres, shapes, fontsize=fontsize)
        ax.tick_params(length=0)
        ax.set_title(f"{form.upper()}: leave-one-out NN accuracy {accuracies[form]:.2f}")
    fig.colorbar(im, ax=axes, shrink=0.8, label="weight correlation (clipped to [0, 1])")
    fig.suptitle(f"DMP weight correlation, LASA handwriting ({n} demos, {len(shapes)} shapes)")
    return fig


def main(argv=None) -> dict:
    args = parse_args(NAME, "Movement recognition by DMP weight correlation (Sec. 3.7)", argv)
    t0 = time.perf_counter()
    shapes = list(QUICK_SHAPES) if args.quick else lasa_shapes(single_pattern=True)
    data = load_lasa(shapes)
    demos = [d.resample(N_SAMPLES) for name in shapes for d in data[name]]
    labels = np.array([shapes.index(d.shape) for d in demos])
    positions = np.stack([d.positions for d in demos])  # [N, T, 2] metres
    dts = np.array([d.dt for d in demos])
    log(f"loaded {len(demos)} LASA demos of {len(shapes)} shapes, resampled to {N_SAMPLES} samples")

    sims, acc, means = {}, {}, {}
    for form in FORMULATIONS:
        cfg = DMPConfig(n_dims=2, n_basis=N_BASIS, formulation=form)
        params = fit_batch(cfg, positions, dts)
        sims[form] = np.asarray(similarity_matrix(params), dtype=np.float64)
        acc[form], _ = nn_accuracy(sims[form], labels)
        means[form] = same_other_means(sims[form], labels)
        if form == "bts":
            # BTS scales f by g - x0: a dimension with goal == start cannot be fitted (weights 0).
            span = np.abs(positions[:, -1] - positions[:, 0])
            flat = int(np.sum(np.any(span <= 1e-8, axis=1)))
            if flat:
                log(f"bts: {flat} demos have goal == start in one dimension (weights 0 there)")
        log(
            f"{form}: nn accuracy {acc[form]:.3f}, mean correlation same shape "
            f"{means[form][0]:.3f} / other shapes {means[form][1]:.3f}"
        )

    metrics = {
        "nn_accuracy": acc["ats"],
        "n_demos": len(demos),
        "n_shapes": len(shapes),
        "nn_accuracy_bts": acc["bts"],
        "nn_accuracy_ats": acc["ats"],
        "shapes": shapes,
        "chance_accuracy": chance_accuracy(labels),
        "mean_correlation_same_shape_bts": means["bts"][0],
        "mean_correlation_other_shape_bts": means["bts"][1],
        "mean_correlation_same_shape_ats": means["ats"][0],
        "mean_correlation_other_shape_ats": means["ats"][1],
        "n_basis": N_BASIS,
        "width_scale": cfg.width_scale,  # library default; the matrices depend on it
        "K": cfg.K,
        "s_min": cfg.s_min,
        "n_samples": N_SAMPLES,
        "quick": bool(args.quick),
        "wall_s": time.perf_counter() - t0,
    }
    write_metrics(args.dir, metrics)
    save_figure(plot(sims, labels, shapes, acc), args.dir, "recognition_matrix.png")
    return metrics


if __name__ == "__main__":
    main()
