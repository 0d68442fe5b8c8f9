"""GP task-error model for the arm's kinematic chain (thesis Sec. 6.3, Table 6.2, Fig. 6.6).

The simulation is the ``arm`` task (``jaxasm.sim.tasks.arm``, native MuJoCo, the ``head``
scene's 7-DOF arm): compliant joint transmissions sag under gravity, so the settled marker pose
departs from the rigid forward model at the encoder readings by a load- and posture-dependent
amount; the camera sees the marker cube in a base frame with a fixed mounting error (Sec. 6.3.1),
with noise, and misses about 20 % of the postures (Sec. 6.3: about 120 of 150).

A logged pool of task postures (1786, Sec. 6.1.2, ``arm.logged_pool``) around a few pre-grasp
postures; k-means in joint space picks k = 150 training postures; testing uses 150 other random
pool postures, each scored against its observation (the detection draw thins the training set
only). One NumPy generator (``--seed``) draws the pool, the test postures, then the training and
the test observations (``arm.sample_states``).

Pipeline: the fixed offset H minimising the pose error of H o FK against the observations
(``jaxasm.gp.fit_fixed_transform``), then six GPs on the 7 encoder readings learn the remaining
error [dx, dy, dz, roll, pitch, yaw] (``jaxasm.gp.fit``), applied as a correction.

Metrics (``metrics.json``), Table 6.2: ``err_fk_cm``, ``err_fko_cm``, ``err_fkogp_cm`` (mean
absolute error in x, y, z) and ``err_fk_deg``, ``err_fko_deg``, ``err_fkogp_deg`` (roll, pitch,
yaw), each with a ``_std`` companion; ``link_deflection_max_deg``, the largest simulated
encoder-to-link difference, shows where the error comes from. Figure ``fig6_6_arm_errors.png``.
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
from jaxasm.sim.tasks import arm

COMPONENTS = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Learning settings (the simulator's are ``arm.ArmConfig``)."""

    k: int = 150
    n_test: int = 150
    n_restarts: int = 2


# Quick: about 80 detected training postures in 7-D (the full run has about 120); with the 32
# of a 40-posture quick run the GP could not beat the offset in every component.
QUICK = Settings(k=100, n_test=60)


def observe(task, rng, q_m):
    """Settle each posture [n, 7] (draws from ``rng``): plan, world, sensors [n, ...] and the
    settled configurations qpos [n, nq] (T = 1)."""
    states = arm.sample_states(task.config, rng, len(q_m))
    traces = [
        task.rollout(task.model, jax.tree.map(lambda a, i=i: a[i], states), q)
        for i, q in enumerate(q_m)
    ]
    return tuple(
        jax.tree.map(lambda *a: np.stack(a)[:, 0], *parts)
        for parts in zip(*((t.plan, t.world, t.sensors, t.qpos) for t in traces))
    )


def split_errors(err: np.ndarray) -> dict:
    """Mean and std of |error| per component: cm for x, y, z and degrees for roll, pitch, yaw."""
    a = np.abs(np.asarray(err))
    scale = np.array([100.0] * 3 + [np.rad2deg(1.0)] * 3)
    a = a * scale[None, :]
    return {"mean": a.mean(axis=0), "std": a.std(axis=0)}


def figure(out, errors: dict) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(6, 1, figsize=(9, 11), sharex=True)
    scale = np.array([100.0] * 3 + [np.rad2deg(1.0)] * 3)
    colours = {"FK": "tab:red", "FK+O": "tab:orange", "FK+O+GP": "tab:green"}
    for c, ax in enumerate(axes):
        for name, err in errors.items():
            ax.plot(
                np.asarray(err)[:, c] * scale[c],
                ".-",
                lw=0.7,
                ms=3,
                color=colours[name],
                label=name,
            )
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{COMPONENTS[c]} [{'cm' if c < 3 else 'deg'}]")
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[-1].set_xlabel("test configuration")
    fig.suptitle("Fig. 6.6 (simulated): arm pose error against the observed marker")
    save_figure(fig, out, "fig6_6_arm_errors.png")


def main(argv=None):
    # float64 for the GP fits and the transform fits; switched on here, not at import, so that
    # importing this module (the tests do) does not change the dtype of everything after.
    jax.config.update("jax_enable_x64", True)
    args = parse_args("calibration_arm", __doc__.splitlines()[0], argv)
    settings = QUICK if args.quick else Settings()
    rng = np.random.default_rng(args.seed)
    key = jax.random.key(args.seed)
    task = tasks.load("arm", config=arm.quick_config() if args.quick else None)
    pool = arm.logged_pool(task.config, task.model, rng)
    log(f"pool of {len(pool)} logged postures; k-means to {settings.k}")
    train_idx = np.asarray(gp.select_configurations(key, pool, settings.k))
    rest = np.setdiff1d(np.arange(len(pool)), train_idx)
    test_idx = rng.choice(rest, size=settings.n_test, replace=False)
    mount = gp.transform.exp_delta(jnp.asarray(task.config.mount_error))

    plan, world, sensors, _ = observe(task, rng, pool[train_idx])
    detected = sensors.detected
    q_tr = pool[train_idx][detected]
    fk_tr, obs_tr = (jax.tree.map(lambda a: a[detected], t) for t in (plan.fk, sensors.marker))
    defl_tr = world.q - plan.q_m
    log(
        f"training: {int(detected.sum())} of {len(train_idx)} postures detected; settle steps "
        f"<= {world.settle_steps.max()} ({int((~world.settled).sum())} cut off); "
        f"max link deflection {np.rad2deg(np.abs(defl_tr).max()):.2f} deg"
    )
    plan, world, sensors, q_te = observe(task, rng, pool[test_idx])
    fk_te, obs_te, defl_te = plan.fk, sensors.marker, world.q - plan.q_m

    offset, info = gp.fit_fixed_transform(fk_tr, obs_tr, side="left")
    log(
        f"fixed offset: training RMS {100 * float(info.rms_translation):.2f} cm, "
        f"{np.rad2deg(float(info.rms_rotation)):.2f} deg"
    )
    n_tr, n_te = len(q_tr), len(test_idx)
    fko_tr = gp.compose(gp.transform.broadcast(offset, n_tr), fk_tr)
    targets = np.asarray(gp.pose_error(fko_tr, obs_tr))
    model = gp.fit(q_tr, targets, key=key, n_restarts=settings.n_restarts)
    log(
        "GP log marginal likelihood per output: "
        + ", ".join(f"{v:.1f}" for v in np.asarray(model.log_marginal_likelihood))
    )

    fko_te = gp.compose(gp.transform.broadcast(offset, n_te), fk_te)
    correction, _ = gp.predict(model, pool[test_idx])
    fkogp_te = gp.apply_correction(fko_te, correction)
    errors = {
        "FK": np.asarray(gp.pose_error(fk_te, obs_te)),
        "FK+O": np.asarray(gp.pose_error(fko_te, obs_te)),
        "FK+O+GP": np.asarray(gp.pose_error(fkogp_te, obs_te)),
    }
    stats = {name: split_errors(err) for name, err in errors.items()}
    for name, s in stats.items():
        log(
            f"{name:8s} "
            + "  ".join(f"{c} {m:.2f}±{d:.2f}" for c, m, d in zip(COMPONENTS, s["mean"], s["std"]))
        )
    figure(args.dir, errors)
    settled = q_te[:8]  # one frame per settled test posture
    save_rollouts(
        args,
        task,
        {"test postures": settled},
        "arm",
        "settled test postures of the arm, whose marker the head's camera observes (Sec. 6.3)",
        fps=2.0,
    )
    metrics = {
        "n_pool": len(pool),
        "k": settings.k,
        "n_train": n_tr,
        "n_test": n_te,
        "link_deflection_max_deg": float(
            np.rad2deg(np.abs(np.concatenate([defl_tr, defl_te])).max())
        ),
        "offset_error_cm": float(
            100 * np.linalg.norm(np.asarray(offset.translation - mount.translation))
        ),
        "gp_log_marginal_likelihood": np.asarray(model.log_marginal_likelihood),
    }
    for name, tag in (("FK", "fk"), ("FK+O", "fko"), ("FK+O+GP", "fkogp")):
        s = stats[name]
        metrics[f"err_{tag}_cm"] = s["mean"][:3]
        metrics[f"err_{tag}_deg"] = s["mean"][3:]
        metrics[f"err_{tag}_cm_std"] = s["std"][:3]
        metrics[f"err_{tag}_deg_std"] = s["std"][3:]
    write_metrics(args.dir, metrics)


if __name__ == "__main__":
    main()
