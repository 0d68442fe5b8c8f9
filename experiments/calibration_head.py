"""GP task-error model for the head's kinematic chain (thesis Sec. 6.2, Table 6.1, Fig. 6.4).

Simulated setup (MuJoCo, the ``head`` scene): two pan/tilt units stacked on a neck; the upper
tilt servo is soft and a counterbalancing spring (a spatial tendon whose moment arm changes with
the tilt) helps it against gravity. For every commanded neck configuration the head is simulated
until it settles, so the stereo camera's true pose departs from the rigid forward model in a
configuration-dependent, non-linear way. The camera also sits slightly off its CAD mounting
(the fixed error of Sec. 6.2.1). It sees the 4 x 8 markers of the calibration target that fall in
its field of view (15 deg half-angle), each as a 6-D pose in the camera frame with detection
noise, and misses about 10 % of them (lighting).

Training (Sec. 6.2): lower pan at -90, -45, 0, 45, 90 deg and lower tilt straight or forward
(10 lower configurations), the upper unit pointing the camera at 6 locations on the target: 60
configurations. Testing: 60 configurations with the lower unit at one of the 10 training
configurations and the upper unit pointing at uniformly sampled target locations.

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
import mujoco
import numpy as np

from experiments._common import log, parse_args, pyplot, save_figure, write_metrics
from jaxasm import gp
from jaxasm.sim.scene import load_scene

HEAD_JOINTS = ("lower_pan", "lower_tilt", "upper_pan", "upper_tilt")
N_MARKERS = 32


@dataclasses.dataclass(frozen=True)
class Settings:
    """Experiment settings (SI units; angles in radians unless named _deg)."""

    lower_pans_deg: tuple[float, ...] = (-90.0, -45.0, 0.0, 45.0, 90.0)
    lower_tilts: tuple[float, ...] = (0.0, 0.6)  # straight, all the way forward
    n_train_targets: int = 6
    n_test: int = 60
    fov_deg: float = 15.0  # half-angle of the usable field of view
    miss_rate: float = 0.1
    pos_noise: float = 0.001  # m per axis, marker position in the camera frame
    rot_noise_deg: float = 1.0  # deg per axis, marker orientation
    mount_error: tuple[float, ...] = (0.01, -0.015, 0.008, 0.004, -0.003, 0.005)  # rotvec, m
    target_error: tuple[float, ...] = (0.0, 0.0, 0.02, 0.01, -0.01, 0.0)  # initial guess of Y
    settle_tol: float = 1e-7
    max_settle_steps: int = 5000
    rotation_weight: float = 0.05  # m per rad in the fixed-transform fits
    n_restarts: int = 2


QUICK = Settings(lower_pans_deg=(-90.0, 0.0, 90.0), n_test=24, max_settle_steps=3000)


def rigid(pos, quat) -> gp.RigidTransform:
    return gp.RigidTransform(jnp.asarray(quat), jnp.asarray(pos))


def _quat_of(mat) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, np.float64).reshape(9))
    return q if q[0] >= 0 else -q


class HeadSim:
    """The head of the ``head`` scene: settled (true) and rigid (model) kinematics."""

    def __init__(self, settings: Settings):
        spec, model = load_scene("head")
        self.model, self.settings = model, settings
        self.home = model.key_qpos[spec.home_key].copy()
        self.qpos = np.array([model.jnt_qposadr[model.joint(n).id] for n in HEAD_JOINTS])
        self.act = np.array([model.actuator(n).id for n in HEAD_JOINTS])
        # The arm (torque motors, not used here) is held at home by stiff joint springs.
        arm = [model.joint(f"arm_j{i}").id for i in range(1, 8)]
        for j in range(model.njnt):
            if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and j not in self._head_ids():
                model.jnt_stiffness[j] = 5.0
        model.jnt_stiffness[arm] = 5000.0
        model.dof_damping[[model.jnt_dofadr[j] for j in arm]] = 200.0
        model.qpos_spring[:] = self.home
        self.cam = model.site("cam_left").id
        self.ut_body = model.body("upper_tilt").id
        self.upper_pan_body = model.body("upper_pan").id
        target = model.body("calib_target").id
        self.markers = np.array([model.site(f"m{r}{c}").id for r in range(4) for c in range(8)])
        self.data = mujoco.MjData(model)
        self.fk_data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, self.fk_data)
        self.target_pose = rigid(
            self.fk_data.xpos[target].copy(), _quat_of(self.fk_data.xmat[target])
        )
        # marker poses in the target frame (sites of the target body, its orientation)
        self.marker_local = rigid(
            model.site_pos[self.markers].copy(), np.tile([1.0, 0.0, 0.0, 0.0], (N_MARKERS, 1))
        )
        # camera in the upper-tilt link, as designed (the model's X)
        self.x_nominal = rigid(model.site_pos[self.cam].copy(), model.site_quat[self.cam].copy())

    def _head_ids(self):
        return [self.model.joint(n).id for n in HEAD_JOINTS]

    def fk(self, c: np.ndarray) -> gp.RigidTransform:
        """Rigid forward model H_B^UT(theta): the upper-tilt link pose at commanded angles c [4]."""
        self.fk_data.qpos[:] = self.home
        self.fk_data.qpos[self.qpos] = c
        mujoco.mj_kinematics(self.model, self.fk_data)
        return rigid(
            self.fk_data.xpos[self.ut_body].copy(), _quat_of(self.fk_data.xmat[self.ut_body])
        )

    def settle(self, c: np.ndarray) -> tuple[gp.RigidTransform, int]:
        """Command c [4] (position servos), simulate to rest; the true upper-tilt link pose."""
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:] = self.home
        data.qpos[self.qpos] = c
        data.ctrl[:] = 0.0
        data.ctrl[self.act] = c
        for step in range(self.settings.max_settle_steps):
            mujoco.mj_step(model, data)
            if step > 20 and np.max(np.abs(data.qvel)) < self.settings.settle_tol:
                break
        mujoco.mj_kinematics(model, data)
        pose = rigid(data.xpos[self.ut_body].copy(), _quat_of(data.xmat[self.ut_body]))
        return pose, step + 1

    def aim(self, lower: tuple[float, float], point: np.ndarray) -> np.ndarray:
        """Neck angles [4]: the lower unit at ``lower``, the upper unit pointing the link's x axis
        (the camera's optical axis) from the tilt axis at the world point [3] (IK of Sec. 6.2)."""
        self.fk_data.qpos[:] = self.home
        self.fk_data.qpos[self.qpos] = np.array([lower[0], lower[1], 0.0, 0.0])
        mujoco.mj_kinematics(self.model, self.fk_data)
        rot = self.fk_data.xmat[self.upper_pan_body].reshape(3, 3)
        d = rot.T @ (point - self.fk_data.xpos[self.ut_body])
        pan = np.arctan2(d[1], d[0])
        tilt = np.arctan2(-d[2], np.hypot(d[0], d[1]))  # about +y: positive tilts down
        return np.array([lower[0], lower[1], pan, tilt])


def sense(sim: HeadSim, settings: Settings, configs, mount, rng):
    """Settle each configuration and detect markers.

    Returns:
        fk [n_cfg] rigid link poses, sensed marker poses [n_cfg, 32] in the camera frame (noisy),
        a visibility mask [n_cfg, 32], and the settle steps.
    """
    fk_list, sensed_q, sensed_p, mask, steps = [], [], [], [], []
    markers_world = gp.compose(gp.transform.broadcast(sim.target_pose, N_MARKERS), sim.marker_local)
    half = np.deg2rad(settings.fov_deg)
    for c in configs:
        fk_list.append(sim.fk(c))
        link, n = sim.settle(c)
        steps.append(n)
        cam_true = gp.compose(gp.compose(link, sim.x_nominal), mount)
        in_cam = gp.compose(gp.transform.broadcast(gp.inverse(cam_true), N_MARKERS), markers_world)
        p = np.asarray(in_cam.translation)
        angle = np.arctan2(np.hypot(p[:, 0], p[:, 1]), p[:, 2])
        visible = (
            (p[:, 2] > 0.1) & (angle < half) & (rng.uniform(size=N_MARKERS) > settings.miss_rate)
        )
        noise = np.concatenate(
            [
                settings.pos_noise * rng.normal(size=(N_MARKERS, 3)),
                np.deg2rad(settings.rot_noise_deg) * rng.normal(size=(N_MARKERS, 3)),
            ],
            axis=1,
        )
        noisy = gp.apply_correction(in_cam, jnp.asarray(noise))
        sensed_q.append(np.asarray(noisy.quat))
        sensed_p.append(np.asarray(noisy.translation))
        mask.append(visible)
    fk = gp.RigidTransform(
        jnp.stack([f.quat for f in fk_list]), jnp.stack([f.translation for f in fk_list])
    )
    sensed = rigid(np.asarray(sensed_p), np.asarray(sensed_q))
    return fk, sensed, np.asarray(mask), np.asarray(steps)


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
    dev_r = np.zeros_like(pos)
    per_p, per_r = np.full((N_MARKERS, 3), np.nan), np.full((N_MARKERS, 3), np.nan)
    counts = np.bincount(marker, minlength=N_MARKERS)
    for j in range(N_MARKERS):
        sel = marker == j
        if sel.sum() < 2:
            continue
        dev_p[sel] = pos[sel] - pos[sel].mean(axis=0)
        q = quat[sel] * np.sign(quat[sel] @ quat[sel][0])[:, None]
        mean_q = q.mean(axis=0)
        mean_q /= np.linalg.norm(mean_q)
        mean = rigid(np.zeros((sel.sum(), 3)), np.tile(mean_q, (sel.sum(), 1)))
        dev_r[sel] = np.asarray(gp.pose_error(mean, rigid(np.zeros((sel.sum(), 3)), q)))[:, 3:]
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
    # tests can import the simulation helpers without changing the dtype of everything after.
    jax.config.update("jax_enable_x64", True)
    args = parse_args("calibration_head", __doc__.splitlines()[0], argv)
    settings = QUICK if args.quick else Settings()
    rng = np.random.default_rng(args.seed)
    key = jax.random.key(args.seed)
    sim = HeadSim(settings)
    lowers = [(np.deg2rad(p), t) for p in settings.lower_pans_deg for t in settings.lower_tilts]
    # target region: the marker grid in the world, with a margin
    grid = np.asarray(gp.transform_points(sim.target_pose, sim.marker_local.translation))
    lo, hi = grid.min(axis=0)[:2] - 0.03, grid.max(axis=0)[:2] + 0.03
    u = np.linspace(0.2, 0.8, 3)
    spots = [
        np.array([lo[0] + a * (hi[0] - lo[0]), lo[1] + b * (hi[1] - lo[1]), grid[0, 2]])
        for a in (0.3, 0.7)
        for b in u
    ][: settings.n_train_targets]
    train = np.array([sim.aim(low, p) for low in lowers for p in spots])
    test = np.array(
        [
            sim.aim(lowers[rng.integers(len(lowers))], np.array([*rng.uniform(lo, hi), grid[0, 2]]))
            for _ in range(settings.n_test)
        ]
    )
    mount = gp.transform.exp_delta(jnp.asarray(settings.mount_error))
    fk_tr, s_tr, m_tr, steps = sense(sim, settings, train, mount, rng)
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
    fk_te, s_te, m_te, _ = sense(sim, settings, test, mount, rng)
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
