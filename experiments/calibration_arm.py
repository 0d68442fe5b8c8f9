"""GP task-error model for the arm's kinematic chain (thesis Sec. 6.3, Table 6.2, Fig. 6.6).

Simulated setup (MuJoCo, the ``head`` scene: the 7-DOF arm beside the sensor head):

* Cable stretch. Each arm joint is driven through a compliant transmission: the motor-side
  encoder reads the commanded angle q_m, and the link is pulled towards it by a spring of
  stiffness k_j (MuJoCo joint stiffness with spring reference q_m). The arm is simulated from
  rest at q = q_m until it settles under gravity, so the link angles q differ from the encoder
  readings by an amount that depends on the load and the posture; nothing here is a formula the GP
  was designed for. The forward model FK(q_m) is the rigid kinematics at the encoder readings.
* The marker cube (in place of the hand, same weight) is seen by the stereo camera: its pose is the
  settled pose of the ``grasp`` site, expressed in a base frame that differs from the model's by a
  fixed mounting error (the systematic error of Sec. 6.3.1), plus detection noise; about 20 % of
  the postures are not detected (Sec. 6.3: about 120 of 150).
* A logged pool of task postures (1786, Sec. 6.1.2) around a few pre-grasp postures; k-means in
  joint space picks k = 150 training postures; testing uses 150 other random pool postures.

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
import mujoco
import numpy as np

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics
from jaxasm import gp
from jaxasm.sim.scene import load_scene

COMPONENTS = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Experiment settings (SI units; angles in radians unless named _deg)."""

    n_pool: int = 1786
    k: int = 150
    n_test: int = 150
    detect_rate: float = 0.8
    # Transmission stiffness per joint (N m / rad): shoulder to wrist.
    stiffness: tuple[float, ...] = (900.0, 700.0, 500.0, 500.0, 120.0, 120.0, 40.0)
    settle_damping: float = 1.0  # x critical damping of the arm joints while settling (no static
    # effect: only the speed of settling changes)
    settle_tol: float = 1e-6  # rad/s: settled when every joint speed is below this
    max_settle_steps: int = 4000
    pos_noise: float = 0.0015  # m, marker detection noise (per axis)
    rot_noise_deg: float = 0.3  # deg, marker orientation noise (per axis)
    mount_error: tuple[float, ...] = (0.012, -0.018, 0.025, 0.015, -0.01, 0.02)  # rotvec, m
    task_spread: float = 0.2  # rad, spread of the logged postures around each task posture
    n_tasks: int = 8
    n_restarts: int = 2


# Quick: about 80 detected training postures in 7-D (the full run has about 120); with the 32
# of a 40-posture quick run the GP could not beat the offset in every component.
QUICK = Settings(n_pool=600, k=100, n_test=60, max_settle_steps=2000)


class ArmSim:
    """The arm of the ``head`` scene with compliant joints, and its rigid forward model."""

    def __init__(self, settings: Settings):
        spec, model = load_scene("head")
        self.spec, self.model, self.settings = spec, model, settings
        self.home = model.key_qpos[spec.home_key].copy()
        self.arm_qpos = np.asarray(spec.arm_qpos)
        arm_joints = [model.joint(f"arm_j{i}").id for i in range(1, 8)]
        # Every hinge is held at its home angle by a spring; the arm joints get the transmission
        # stiffness with the encoder reading as reference (set per posture in `settle`).
        for j in range(model.njnt):
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                model.jnt_stiffness[j] = 5.0
                model.dof_damping[model.jnt_dofadr[j]] = 2.0  # settles faster; no static effect
        for j, k in zip(arm_joints, settings.stiffness):
            model.jnt_stiffness[j] = k
            # about critical damping while settling (2 sqrt(k I), I ~ 1 / dof_invweight0)
            dof = model.jnt_dofadr[j]
            inertia = 1.0 / model.dof_invweight0[dof]
            model.dof_damping[dof] = settings.settle_damping * 2.0 * np.sqrt(k * inertia)
        model.qpos_spring[:] = self.home
        self.head_act = [
            model.actuator(n).id for n in ("lower_pan", "lower_tilt", "upper_pan", "upper_tilt")
        ]
        self.head_qpos = [
            model.jnt_qposadr[model.joint(n).id]
            for n in ("lower_pan", "lower_tilt", "upper_pan", "upper_tilt")
        ]
        self.data = mujoco.MjData(model)
        self.fk_data = mujoco.MjData(model)
        self.site = spec.grasp_site
        self.ranges = model.jnt_range[arm_joints]

    def _site_pose(self, data) -> tuple[np.ndarray, np.ndarray]:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site])
        quat = quat if quat[0] >= 0 else -quat
        return data.site_xpos[self.site].copy(), quat

    def fk(self, q_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rigid forward model: the marker pose at the encoder readings q_m [7]."""
        self.fk_data.qpos[:] = self.home
        self.fk_data.qpos[self.arm_qpos] = q_m
        mujoco.mj_kinematics(self.model, self.fk_data)
        return self._site_pose(self.fk_data)

    def settle(self, q_m: np.ndarray):
        """Simulate from rest at q = q_m until the arm settles; (marker pos, quat, link q)."""
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:] = self.home
        data.qpos[self.arm_qpos] = q_m
        model.qpos_spring[self.arm_qpos] = q_m
        data.ctrl[:] = 0.0
        data.ctrl[self.head_act] = self.home[self.head_qpos]
        for step in range(self.settings.max_settle_steps):
            mujoco.mj_step(model, data)
            if step > 20 and np.max(np.abs(data.qvel)) < self.settings.settle_tol:
                break
        mujoco.mj_kinematics(model, data)
        pos, quat = self._site_pose(data)
        return pos, quat, data.qpos[self.arm_qpos].copy(), step + 1


def logged_pool(sim: ArmSim, settings: Settings, rng: np.random.Generator) -> np.ndarray:
    """[n_pool, 7] encoder readings of logged task postures around a few pre-grasp postures.

    Task postures are the home posture turned about the base and bent at shoulder, elbow and
    wrist; logged postures scatter around them (Gaussian, ``task_spread``) and keep the marker
    at least 10 cm above the table and the joints within their ranges.
    """
    home = sim.home[sim.arm_qpos]
    tasks = home + rng.uniform(-1.0, 1.0, (settings.n_tasks, 7)) * np.array(
        [0.7, 0.25, 0.5, 0.35, 0.6, 0.35, 0.8]
    )
    pool = []
    lo, hi = sim.ranges[:, 0] + 0.05, sim.ranges[:, 1] - 0.05
    while len(pool) < settings.n_pool:
        q = tasks[rng.integers(settings.n_tasks)] + settings.task_spread * rng.normal(size=7)
        if np.all((q > lo) & (q < hi)) and sim.fk(q)[0][2] > 0.1:
            pool.append(q)
    return np.asarray(pool)


def rigid(pos: np.ndarray, quat: np.ndarray) -> gp.RigidTransform:
    return gp.RigidTransform(jnp.asarray(quat), jnp.asarray(pos))


def observe(sim, q_m, mount, settings, rng):
    """Settle each posture; return the rigid FK poses, noisy observations and diagnostics."""
    fk_pos, fk_quat, ob_pos, ob_quat, deflection, steps = [], [], [], [], [], []
    for q in q_m:
        p, qt = sim.fk(q)
        fk_pos.append(p)
        fk_quat.append(qt)
        tp, tq, q_link, n = sim.settle(q)
        ob_pos.append(tp)
        ob_quat.append(tq)
        deflection.append(q_link - q)
        steps.append(n)
    fk = rigid(np.asarray(fk_pos), np.asarray(fk_quat))
    settled = rigid(np.asarray(ob_pos), np.asarray(ob_quat))
    true = gp.compose(gp.transform.broadcast(mount, len(q_m)), settled)
    noise = np.concatenate(
        [
            settings.pos_noise * rng.normal(size=(len(q_m), 3)),
            np.deg2rad(settings.rot_noise_deg) * rng.normal(size=(len(q_m), 3)),
        ],
        axis=1,
    )
    obs = gp.apply_correction(true, jnp.asarray(noise))
    return fk, obs, np.asarray(deflection), np.asarray(steps)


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
    # tests can import the simulation helpers without changing the dtype of everything after.
    jax.config.update("jax_enable_x64", True)
    args = parse_args("calibration_arm", __doc__.splitlines()[0], argv)
    settings = QUICK if args.quick else Settings()
    rng = np.random.default_rng(args.seed)
    key = jax.random.key(args.seed)
    sim = ArmSim(settings)
    pool = logged_pool(sim, settings, rng)
    log(f"pool of {len(pool)} logged postures; k-means to {settings.k}")
    train_idx = np.asarray(gp.select_configurations(key, pool, settings.k))
    rest = np.setdiff1d(np.arange(len(pool)), train_idx)
    test_idx = rng.choice(rest, size=settings.n_test, replace=False)
    mount = gp.transform.exp_delta(jnp.asarray(settings.mount_error))

    fk_tr, obs_tr, defl_tr, steps_tr = observe(sim, pool[train_idx], mount, settings, rng)
    detected = rng.uniform(size=len(train_idx)) < settings.detect_rate
    q_tr = pool[train_idx][detected]
    fk_tr, obs_tr = (jax.tree.map(lambda a: a[detected], t) for t in (fk_tr, obs_tr))
    log(
        f"training: {int(detected.sum())} of {len(train_idx)} postures detected; settle steps "
        f"<= {steps_tr.max()}; max link deflection {np.rad2deg(np.abs(defl_tr).max()):.2f} deg"
    )
    fk_te, obs_te, defl_te, _ = observe(sim, pool[test_idx], mount, settings, rng)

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
