"""GP task-error model for the head's kinematic chain (thesis Sec. 6.2, Table 6.1, Fig. 6.4).

The simulation is the ``head`` task (``jaxasm.sim.tasks.head``, native MuJoCo): two pan/tilt
units whose soft upper tilt servo and counterbalancing spring bend under gravity, so the settled
camera pose departs from the rigid forward model in a configuration-dependent way; the camera
sits slightly off its CAD mounting (the fixed error of Sec. 6.2.1) and sees the 4 x 8 markers of
the calibration target in its field of view with noise, missing about 10 % of them.

Training (Sec. 6.2, the task's demonstration): lower pan at -90, -45, 0, 45, 90 deg and lower
tilt straight or forward (10 lower configurations), the upper unit pointing the camera at 6
locations on the target: 60 configurations. Testing: 60 configurations with the lower unit at one
of the 10 training configurations and the upper unit pointing at uniformly sampled target
locations. One NumPy generator (``--seed``) draws the test configurations, then the training and
the test detections (``head.sample_states``).

Pipeline: (1) the two fixed transforms of Sec. 6.2.1, camera in the upper-tilt link X = H_UT^LC
and target in the base Y = H_T^B, from fk_i o X o sensed_ij = Y o target_j by alternating least
squares (``jaxasm.gp.fit_two_transforms``); (2) per training configuration, the camera-pose
correction D_i with fk_i o X o D_i o sensed_ij = Y o target_j (``fit_fixed_transform`` over that
configuration's markers), and six GPs on the 4 neck angles learn D as a 6-vector (Sec. 6.2.2);
(3) at test time every detected marker's pose in the base frame is fk o X o sensed (FK) or
fk o X o D(theta) o sensed (FK + GP). A perfect model puts each marker at one pose: Table 6.1 is
the spread of each marker's estimates over the test configurations.

Metrics (``metrics.json``), Table 6.1: ``std_fk_cm``, ``std_fkgp_cm`` (pooled per-marker
standard deviation in x, y, z) and ``std_fk_deg``, ``std_fkgp_deg`` (roll, pitch, yaw), the
number of marker poses, and per-marker values. Figure ``fig6_4_head_marker_std.png``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics
from experiments._render import save_rollouts
from jaxasm import gp
from jaxasm.sim import tasks
from jaxasm.sim.tasks import head

N_MARKERS = head.N_MARKERS
_pose_error = jax.jit(gp.pose_error)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Learning settings (the simulator's are ``head.HeadConfig``)."""

    n_test: int = 60
    target_error: tuple[float, ...] = (0.0, 0.0, 0.02, 0.01, -0.01, 0.0)  # initial guess of Y
    rotation_weight: float = 0.05  # m per rad in the fixed-transform fits
    n_restarts: int = 2


QUICK = Settings(n_test=24)


def observe(task, rng, commands):
    """Settle and detect at each command [n, 4] (draws from ``rng``).

    Returns:
        fk [n] rigid link poses, sensed marker poses [n, 32] in the camera frame (noisy), a
        visibility mask [n, 32], the settle steps [n] and the settled configurations [n, nq].
    """
    states = head.sample_states(task.config, rng, len(commands))
    traces = [
        task.rollout(task.model, jax.tree.map(lambda a, i=i: a[i], states), c)
        for i, c in enumerate(commands)
    ]
    plan, world, sensors, qpos = (
        jax.tree.map(lambda *a: np.stack(a)[:, 0], *parts)  # [n, ...] (T = 1)
        for parts in zip(*((t.plan, t.world, t.sensors, t.qpos) for t in traces))
    )
    return plan.link_fk, sensors.markers, sensors.visible, world.settle_steps, qpos


def flat_detections(fk, sensed, mask, sim):
    """Detections as flat pose lists: fk_i, sensed_ij, target_j, and (config, marker) ids."""
    cfg, mk = np.nonzero(mask)
    take = lambda t, *idx: jax.tree.map(lambda a: a[idx], t)  # noqa: E731
    return take(fk, cfg), take(sensed, cfg, mk), take(sim.marker_local, mk), cfg, mk


def _item(t: gp.RigidTransform, i: int) -> gp.RigidTransform:
    """The i-th transform of a batch."""
    return gp.RigidTransform(t.quat[i], t.translation[i])


def camera_corrections(fk, sensed, mask, x, y, sim, settings) -> np.ndarray:
    """[n_cfg, 6] camera-pose correction D_i per configuration (as pose errors of identity).

    D_i minimises the error of D_i o sensed_ij against (fk_i o X)^-1 o Y o target_j over the
    markers j detected in configuration i (zero weights pad to 32 markers: one compilation).
    """
    ident = gp.transform.identity()
    predicted_world = gp.compose(gp.transform.broadcast(y, N_MARKERS), sim.marker_local)
    out = []
    for i in range(mask.shape[0]):
        cam = gp.compose(_item(fk, i), x)
        want = gp.compose(gp.transform.broadcast(gp.inverse(cam), N_MARKERS), predicted_world)
        seen = _item(sensed, i)
        if mask[i].sum() < 3:
            out.append(np.zeros(6))
            continue
        d, _ = gp.fit_fixed_transform(
            seen,
            want,
            side="left",
            rotation_weight=settings.rotation_weight,
            init=ident,
            weights=mask[i].astype(np.float64),
        )
        out.append(np.asarray(gp.pose_error(ident, d)))
    return np.asarray(out)


def marker_estimates(fk, sensed, mask, x, corrections=None):
    """Base-frame pose of every detection: fk o X o [D] o sensed; with (config, marker) ids."""
    cfg, mk = np.nonzero(mask)
    cam = gp.compose(fk, gp.transform.broadcast(x, fk.quat.shape[0]))
    if corrections is not None:
        d = gp.apply_correction(
            gp.transform.broadcast(gp.transform.identity(), len(corrections)),
            jnp.asarray(corrections),
        )
        cam = gp.compose(cam, d)
    cam_d = jax.tree.map(lambda a: a[cfg], cam)
    seen = jax.tree.map(lambda a: a[cfg, mk], sensed)
    return gp.compose(cam_d, seen), mk


def marker_spread(est: gp.RigidTransform, marker: np.ndarray):
    """Per-marker std (position cm [32, 3], orientation deg [32, 3]), counts [32], and the pooled
    std over all detections (deviations from each marker's own mean pose)."""
    pos = np.asarray(est.translation)
    quat = np.asarray(est.quat)
    dev_p = np.zeros_like(pos)
    aligned, mean_q = quat.copy(), quat.copy()  # rows of markers seen < 2 times: no deviation
    counts = np.bincount(marker, minlength=N_MARKERS)
    seen = [j for j in range(N_MARKERS) if counts[j] >= 2]
    for j in seen:
        sel = marker == j
        dev_p[sel] = pos[sel] - pos[sel].mean(axis=0)
        aligned[sel] = quat[sel] * np.sign(quat[sel] @ quat[sel][0])[:, None]
        mean = aligned[sel].mean(axis=0)
        mean_q[sel] = mean / np.linalg.norm(mean)
    # one call over every detection (one compilation), the rotation from each mean
    zero = np.zeros_like(pos)
    err = _pose_error(gp.RigidTransform(mean_q, zero), gp.RigidTransform(aligned, zero))
    dev_r = np.asarray(err)[:, 3:]
    per_p, per_r = np.full((N_MARKERS, 3), np.nan), np.full((N_MARKERS, 3), np.nan)
    for j in seen:
        sel = marker == j
        per_p[j] = 100 * dev_p[sel].std(axis=0)
        per_r[j] = np.rad2deg(dev_r[sel].std(axis=0))
    keep = counts[marker] >= 2
    pooled_p = 100 * np.sqrt(np.mean(dev_p[keep] ** 2, axis=0))
    pooled_r = np.rad2deg(np.sqrt(np.mean(dev_r[keep] ** 2, axis=0)))
    return per_p, per_r, counts, pooled_p, pooled_r


def figure(out, fk_stats, gp_stats, est_fk, est_gp) -> None:
    plt = pyplot()
    fig = plt.figure(figsize=(10, 9))
    idx = np.arange(N_MARKERS)
    ax1, ax2, ax3 = (fig.add_subplot(4, 1, i) for i in (1, 2, 3))
    for ax, k, unit in ((ax1, 0, "cm"), (ax2, 1, "deg")):
        ax.bar(idx - 0.2, np.linalg.norm(fk_stats[k], axis=1), 0.4, color="tab:red", label="FK")
        ax.bar(
            idx + 0.2, np.linalg.norm(gp_stats[k], axis=1), 0.4, color="tab:green", label="FK + GP"
        )
        ax.set_ylabel(f"std [{unit}]")
    ax1.legend(fontsize=8)
    ax1.set_title("position (norm of per-axis std)", fontsize=9)
    ax2.set_title("orientation (norm of per-axis std)", fontsize=9)
    ax3.bar(idx, fk_stats[2], color="0.5")
    ax3.set_ylabel("detections")
    ax3.set_xlabel("marker")
    ax4 = fig.add_subplot(4, 1, 4)
    for est, colour, name in ((est_fk, "tab:red", "FK"), (est_gp, "tab:green", "FK + GP")):
        p = np.asarray(est.translation)
        ax4.plot(p[:, 0], p[:, 1], ".", ms=2, color=colour, label=name)
    ax4.set_aspect("equal")
    ax4.set_xlabel("x [m]")
    ax4.set_ylabel("y [m]")
    ax4.legend(fontsize=8)
    fig.suptitle("Fig. 6.4 (simulated): spread of each marker's estimated pose over test configs")
    fig.tight_layout()
    save_figure(fig, out, "fig6_4_head_marker_std.png")


def main(argv=None):
    # float64 for the GP fits and the transform fits; switched on here, not at import, so that
    # importing this module (the tests do) does not change the dtype of everything after.
    jax.config.update("jax_enable_x64", True)
    args = parse_args("calibration_head", __doc__.splitlines()[0], argv)
    settings = QUICK if args.quick else Settings()
    rng = np.random.default_rng(args.seed)
    key = jax.random.key(args.seed)
    task = tasks.load("head", config=head.quick_config() if args.quick else None)
    sim = task.model
    train = task.demonstration(sim).trajectory
    lowers = head.lower_configurations(task.config)
    lo, hi, z = head.target_region(sim)
    test = np.array(
        [
            head.aim(sim, lowers[rng.integers(len(lowers))], np.array([*rng.uniform(lo, hi), z]))
            for _ in range(settings.n_test)
        ]
    )
    mount = gp.transform.exp_delta(jnp.asarray(task.config.mount_error))
    fk_tr, s_tr, m_tr, steps, _ = observe(task, rng, train)
    log(
        f"training: {len(train)} configurations, {int(m_tr.sum())} marker detections, settle "
        f"steps <= {steps.max()}"
    )

    # (1) fixed transforms X = H_UT^LC, Y = H_T^B (Sec. 6.2.1)
    fk_d, sensed_d, target_d, _, _ = flat_detections(fk_tr, s_tr, m_tr, sim)
    y0 = gp.compose(sim.target_pose, gp.transform.exp_delta(jnp.asarray(settings.target_error)))
    x, y, info = gp.fit_two_transforms(
        fk_d,
        sensed_d,
        target_d,
        rotation_weight=settings.rotation_weight,
        init_x=sim.x_nominal,
        init_y=y0,
    )
    log(
        f"fixed transforms: training RMS {100 * float(info.rms_translation):.2f} cm, "
        f"{np.rad2deg(float(info.rms_rotation)):.2f} deg"
    )

    x_error = np.asarray(gp.pose_error(gp.compose(sim.x_nominal, mount), x))

    # (2) per-configuration camera corrections and the six GPs (Sec. 6.2.2)
    corr = camera_corrections(fk_tr, s_tr, m_tr, x, y, sim, settings)
    model = gp.fit(train, corr, key=key, n_restarts=settings.n_restarts)

    # (3) test: spread of each marker's estimates
    fk_te, s_te, m_te, _, q_te = observe(task, rng, test)
    pred, _ = gp.predict(model, test)
    est_fk, mk = marker_estimates(fk_te, s_te, m_te, x)
    est_gp, _ = marker_estimates(fk_te, s_te, m_te, x, np.asarray(pred))
    fk_stats = marker_spread(est_fk, mk)
    gp_stats = marker_spread(est_gp, mk)
    log(f"{int(m_te.sum())} test marker poses; pooled std x, y, z [cm] / roll, pitch, yaw [deg]")
    for name, s in (("FK", fk_stats), ("FK + GP", gp_stats)):
        log(
            f"{name:8s} "
            + " ".join(f"{v:.2f}" for v in s[3])
            + " / "
            + " ".join(f"{v:.2f}" for v in s[4])
        )
    figure(args.dir, fk_stats, gp_stats, est_fk, est_gp)
    settled = q_te[:8]  # one frame per settled test configuration
    save_rollouts(
        args,
        task,
        {"test configurations": settled, "seen by head_cam": settled},
        "head",
        "the first 8 settled test configurations of the head, and what its left camera sees "
        "of the marker target (Sec. 6.2)",
        cameras={"seen by head_cam": "head_cam"},
        fps=2.0,
    )
    write_metrics(
        args.dir,
        {
            "std_fk_cm": fk_stats[3],
            "std_fkgp_cm": gp_stats[3],
            "std_fk_deg": fk_stats[4],
            "std_fkgp_deg": gp_stats[4],
            "n_marker_poses": int(m_te.sum()),
            "n_train_configs": len(train),
            "n_test_configs": len(test),
            "marker_detections": fk_stats[2],
            "per_marker_std_fk_cm": fk_stats[0],
            "per_marker_std_fkgp_cm": gp_stats[0],
            "fixed_transform_rms_cm": 100 * float(info.rms_translation),
            "camera_mount_error_left_cm": float(100 * np.linalg.norm(x_error[:3])),
            "camera_mount_error_left_deg": float(np.rad2deg(np.linalg.norm(x_error[3:]))),
            "gp_log_marginal_likelihood": np.asarray(model.log_marginal_likelihood),
        },
    )


if __name__ == "__main__":
    main()
