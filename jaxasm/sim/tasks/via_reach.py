"""Free-space via-point reach ``"via_reach"``: the smooth task of the gradient checks (issue 25).

The arm of the pour scene (``models/pour_scene.xml``) reaches ``goal`` (15 cm forward by
default) from its home pose; its hand (grasp site) should pass through ``via`` at ``t_via``.
This is the task of docs/own_task.md, built in so that tests and ``experiments/gradient_vs_pi2``
share it, with a squared via-point error (smooth everywhere, where the tutorial's norm has a kink
at zero) so that its gradient is well defined:

    phi_{t_via} = via_weight |p(t_via) - p(0) - via|^2,  all other phi_t = 0,

p the grasp-site position (the PI² cost convention of Table 4.1: immediate costs [T]). The
movement is a 3-D Cartesian DMP (Eq. 3.5) of the grasp-site position tracked by the
operational-space controller of Eq. (5.6)-(5.7) (orientation, posture and fingers held at home)
through ``sim.policy_rollout``: no contact touches the arm (``load`` moves the pour scene's
bottle 0.5 m aside), so the rollout is a smooth function of the DMP parameters.

Protocol (``jaxasm.sim.tasks.base``): ``ViaReachConfig``, ``load -> (MjModel, SceneModel)``,
``reset`` (the home keyframe through ``sim.reset``; ``home_state`` builds the same state with
native MuJoCo, without compiling ``mjx.forward``), ``rollout``, ``cost``, ``outcome ->
ViaReachOutcome``, ``demonstration`` (the straight minimum-jerk reach, which misses the via
point).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxasm import dmp, geometry
from jaxasm.sim import _mjx
from jaxasm.sim.env import SceneModel, SimState, home_mj_data, put_model
from jaxasm.sim.env import reset as sim_reset
from jaxasm.sim.rollout import RolloutConfig, cartesian_policy, policy_rollout
from jaxasm.sim.scene import load_scene
from jaxasm.sim.tasks.base import Demonstration, Trace, register


@dataclasses.dataclass(frozen=True)
class ViaReachConfig:
    """Static settings of the via-point reach (hashable).

    Attributes:
        n_steps: control steps per rollout (default 150: 0.6 s at 4 ms).
        n_substeps: physics steps (the scene's 2 ms) per control step.
        n_basis: basis functions per dimension of the 3-D DMP.
        goal: (3,) end of the reach relative to the start (m).
        via: (3,) via point relative to the start (m).
        t_via: time (s) at which the hand should pass the via point (within the rollout).
        via_weight: weight of the squared via-point error (1/m^2).
        duration: duration (s) of the demonstrated reach (the DMP's tau).
    """

    n_steps: int = 150
    n_substeps: int = 2
    n_basis: int = 10
    goal: tuple = (0.15, 0.0, 0.0)
    via: tuple = (0.075, -0.04, 0.04)
    t_via: float = 0.3
    via_weight: float = 1e4
    duration: float = 0.6

    def __post_init__(self):
        for name in ("n_steps", "n_substeps", "n_basis"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name in ("goal", "via"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"{name} must have 3 entries, got {getattr(self, name)!r}")
        if not (self.duration > 0 and np.isfinite(self.duration)):
            raise ValueError(f"duration must be positive, got {self.duration!r}")
        if not 0 <= self.via_step < self.n_steps:
            raise ValueError(
                f"t_via ({self.t_via} s) must fall within the {self.n_steps} control steps of "
                f"{self.dt} s"
            )

    @property
    def dt(self) -> float:
        """Control period (s): ``n_substeps`` steps of the scene's 2 ms."""
        return self.n_substeps * 0.002

    @property
    def via_step(self) -> int:
        """Control step whose hand position is scored against the via point."""
        return int(round(self.t_via / self.dt))

    @property
    def dmp_config(self) -> dmp.DMPConfig:
        return dmp.DMPConfig(3, n_basis=self.n_basis)


class ViaReachOutcome(NamedTuple):
    """Outcome of one reach: ``success`` (within 1 cm of the via point, not diverged) and
    ``via_error`` [] (m)."""

    success: jax.Array
    via_error: jax.Array


def default_config() -> ViaReachConfig:
    return ViaReachConfig()


BOTTLE_SHIFT = 0.5  # m to the arm's right (-y): out of every reach's way


def load(config: ViaReachConfig):
    """``(mj_model, SceneModel)`` of the pour scene (its 2 ms step: ``config.dt`` assumes it)
    with the bottle's home pose moved ``BOTTLE_SHIFT`` to the right.

    Modelling choice: at its place in the pour scene (8 cm beyond the fingertips) the reaches
    that PI² and the first-order learner found knocked the bottle over (seen in
    ``gradient_vs_pi2``'s rendered reach), which made this a contact task whose cost does not
    see the contact; moved away, the reach is the free-space task the gradient checks need.
    """
    spec, mj_model = load_scene("pour")
    if mj_model.opt.timestep != 0.002:
        raise ValueError(f"the pour scene's timestep changed to {mj_model.opt.timestep}")
    bottle = spec.object_qpos[spec.object_names.index("bottle")]
    mj_model.key_qpos[spec.home_key, bottle + 1] -= BOTTLE_SHIFT
    return mj_model, SceneModel(spec, put_model(mj_model))


def reset(config: ViaReachConfig, model: SceneModel, key: jax.Array) -> SimState:
    """The home keyframe at rest (the pour scene has no reset noise on the arm)."""
    del config
    return sim_reset(model.spec, model.mjx, key)


def home_state(mj_model: mujoco.MjModel, model: SceneModel) -> SimState:
    """``reset``'s state computed by native MuJoCo (``mj_forward``) and put on the device: no
    ``mjx.forward`` to compile. Same dtype as ``model`` (float64 under ``jax_enable_x64``)."""
    data = _mjx.put_data(mj_model, home_mj_data(model.spec, mj_model))
    # put_data keeps MuJoCo's int32 ids; MJX's step returns the default int (int64 under x64).
    int_ = jnp.zeros((), int).dtype
    data = jax.tree.map(lambda a: a.astype(int_) if a.dtype == np.int32 else a, data)
    return SimState(data, jnp.zeros((), bool))


def rollout(config: ViaReachConfig, model: SceneModel, state: SimState, params) -> Trace:
    """A Cartesian DMP reach (Eq. 3.5) tracked by Eq. (5.6)-(5.7); ``world``: grasp site [T, 3]."""
    policy = cartesian_policy(model.spec, params, state.data)
    run = RolloutConfig(config.dmp_config, config.n_steps, n_substeps=config.n_substeps)
    out = policy_rollout(model.spec, run, model.mjx, state, policy)
    return Trace(out.dmp_pos, out.ee_pos, out.sensors, out.valid, out.diverged, out.qpos)


def via_error(config: ViaReachConfig, trace: Trace) -> jax.Array:
    """[] m, the hand's miss of the via point at ``t_via`` (relative to its start)."""
    hand = trace.world
    miss = hand[config.via_step] - hand[0] - jnp.asarray(config.via, hand.dtype)
    return jnp.sqrt(jnp.sum(miss**2))


def cost(config: ViaReachConfig, model: SceneModel, trace: Trace):
    """``(costs [T], valid [])``: ``via_weight * |miss|^2`` at the via step, zero elsewhere."""
    hand = trace.world
    miss = hand[config.via_step] - hand[0] - jnp.asarray(config.via, hand.dtype)
    costs = jnp.zeros(config.n_steps, hand.dtype)
    costs = costs.at[config.via_step].set(config.via_weight * jnp.sum(miss**2))
    return costs, ~trace.diverged & jnp.all(jnp.isfinite(costs))


def outcome(config: ViaReachConfig, model: SceneModel, trace: Trace) -> ViaReachOutcome:
    err = via_error(config, trace)
    return ViaReachOutcome(~trace.diverged & (err < 0.01), err)


def demonstration(config: ViaReachConfig, model: SceneModel, start=None) -> Demonstration:
    """The straight minimum-jerk reach to ``goal`` over ``duration`` and its DMP (LWR fit).

    ``start`` [3]: the home grasp-site position (default: from the home keyframe, native MuJoCo).
    """
    if start is None:
        _, mj_model = load_scene("pour")  # native only: no second mjx.Model on the device
        start = home_mj_data(model.spec, mj_model).site_xpos[model.spec.grasp_site]
    start = np.asarray(start, np.float64)
    n = int(round(config.duration / config.dt)) + 1
    path = geometry.min_jerk_path(start, start + np.asarray(config.goal), n)
    dtype = jnp.zeros(()).dtype  # float64 under jax_enable_x64
    params = dmp.fit(config.dmp_config, np.asarray(path, dtype), config.dt)
    return Demonstration(path, config.dt, params)


register("via_reach", sys.modules[__name__])
