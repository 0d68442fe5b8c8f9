"""Sensor DMPs: expected sensor trajectories as DMPs, their acquisition and smooth switching.

Sec. 5.4.2: an ASM encodes its movement plan *and* its expected sensor trajectories as DMPs, so
that it generates desired movements "along and in sync with anticipated sensor feedback". The
predicted signals F_des(t) are the set points of the sensor feedback term of Eq. (5.4),
zeta = K1 J^T K2 (F - F_des), added to the movement DMP as in Eq. (5.5).

A sensor DMP here is an ordinary ``jaxasm.dmp`` DMP with ``n_dims = S`` signals (one canonical
system for all of them, Sec. 3.4); run it with the movement DMP's tau (pass the same ``tau`` to
``sensor_step`` that the movement DMP gets, e.g. under phase stopping) so prediction and movement
share one phase. The ATS formulation (the ``DMPConfig`` default) is the one to use: force signals
often start and end at the same value (g = x0), where the BTS forcing term vanishes (Sec. 3.6).

Acquisition in three steps (Sec. 5.4.3, Fig. 5.12):
    1. ``fit_sensor_dmp``: the signals recorded during the demonstration, time-aligned, are
       encoded as a DMP.
    2. ``gather_statistics``: the skill is executed under varied starts, goals and object poses;
       the aligned traces give the mean and std (``fit_statistics``, Table 5.1), the nominal
       sensor expectation.
    3. ``update_sensor_dmp``: the sensor DMP is re-fitted to that mean.

Switching (Sec. 5.4.2 and 5.4.5, Fig. 5.16): "the initial conditions of those transformation
systems that encode sensor predictions are also set according to the currently predicted sensor
values", so at a switch ``switch_sensor_dmp`` starts the next skill's sensor DMP at the current
prediction (and, like ``jaxasm.dmp.rollout_sequence``, its rate of change). F_des is then
continuous across the switch, and so is zeta as long as the measurement F is. Restarting from the
stored start of the next skill instead makes zeta jump by K1 J^T K2 (F_des_old - x0_new).

Frames (Sec. 5.4.5 / 5.5.4): with the movement DMP and the sensors in the hand frame the sensor
Jacobian of Eq. (5.4) is the identity; force/torque DMPs encoded in the goal (object) frame are
rotated with ``jaxasm.sim.sensors.wrench_in_frame`` / ``wrench_to_world`` by the caller.

Shapes: signals ``[T, S]``, traces ``[N, T, S]``, a prediction ``[S]`` (``state.pos``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm._validate import (
    check_int,
    check_positive_scalar,
    check_shape,
    is_concrete,
)
from jaxasm.asm.statistics import (
    DEFAULT_MIN_STD,
    SensorStatistics,
    check_training_inputs,
    fit_statistics,
)
from jaxasm.dmp.config import DMPConfig, DMPParams, DMPState
from jaxasm.dmp.fit import fit
from jaxasm.dmp.rollout import check_params, continue_state, init_state, rollout, step


def _check_config(config) -> None:
    if not isinstance(config, DMPConfig):
        raise ValueError(f"config must be a DMPConfig, got {type(config).__qualname__}")


def fit_sensor_dmp(config: DMPConfig, signals, dt, *, method: str = "ridge") -> DMPParams:
    """Step 1 of Fig. 5.12: encode a recorded sensor trajectory as a DMP (Sec. 5.4.3).

    Ridge regression by default: a sensor prediction is used as a set point every control
    cycle, so reproduction accuracy matters more than LWR's locality (Sec. 3.2 fits either way).

    Args:
        config: static DMP settings with ``n_dims == S``.
        signals: [T, S] time-aligned signals, T >= 3, sampled every ``dt``.
        dt: sampling interval in seconds; tau of the result is (T - 1) dt.
        method: ``"ridge"`` or ``"lwr"`` (``jaxasm.dmp.fit``).

    Returns:
        ``DMPParams`` with weights [S, n_basis], start = signals[0], goal = signals[-1].
    """
    _check_config(config)
    check_shape("signals", signals, (None, config.n_dims))
    return fit(config, signals, dt, method=method)


def gather_statistics(
    traces, costs=None, critical_cost=1.0, *, min_std=DEFAULT_MIN_STD, rel_std_floor=None
) -> SensorStatistics:
    """Step 2 of Fig. 5.12: mean and std of the aligned traces of varied executions (Table 5.1).

    Args:
        traces: [N, T, S] aligned traces (``align_trace``) of N executions.
        costs: optional [N] trial costs phi; ``None`` counts every execution with weight 1
            (cost 0), the thesis's plain mean and std of Sec. 5.4.3.
        critical_cost: [] phi_c > 0 of Table 5.1 (only relevant with ``costs``).
        min_std, rel_std_floor: std floors of ``fit_statistics`` (same defaults).

    Returns:
        ``SensorStatistics`` with mean, std [T, S].
    """
    check_shape("traces", traces, (None, None, None))
    n = np.shape(traces)[0]
    if costs is None:
        costs = jnp.zeros((n,), jnp.result_type(traces, float))
    # fit_statistics' value checks, run here on concrete values: inside the jit they are skipped.
    check_training_inputs(traces, costs, critical_cost)
    return _fit_statistics(traces, costs, critical_cost, min_std, rel_std_floor)


@jax.jit
def _fit_statistics(traces, costs, critical_cost, min_std, rel_std_floor):
    # One compiled program instead of fit_statistics' op-by-op dispatch.
    return fit_statistics(
        traces, costs, critical_cost, min_std=min_std, rel_std_floor=rel_std_floor
    )


def update_sensor_dmp(
    config: DMPConfig, params: DMPParams, stats: SensorStatistics, *, method: str = "ridge"
) -> DMPParams:
    """Step 3 of Fig. 5.12: re-fit the sensor DMP to the mean of the gathered traces.

    The T aligned samples of ``stats.mean`` span the movement, so they are spaced
    dt = tau / (T - 1) with the DMP's current tau, which the re-fitted DMP keeps.

    Args:
        config: static DMP settings with ``n_dims == S``.
        params: the sensor DMP of step 1 (its tau is kept).
        stats: statistics of step 2, mean [T, S], T >= 3.
        method: ``"ridge"`` or ``"lwr"``.

    Returns:
        The updated ``DMPParams`` (start = mean[0], goal = mean[-1], same tau).
    """
    _check_config(config)
    check_params(config, params)
    check_shape("stats.mean", stats.mean, (None, config.n_dims))
    n_steps = np.shape(stats.mean)[0]
    if n_steps < 3:
        raise ValueError(f"stats.mean needs at least 3 aligned samples, got {n_steps}")
    tau = jnp.asarray(params.tau, stats.mean.dtype)
    dt = float(tau) / (n_steps - 1) if is_concrete(tau) else tau / (n_steps - 1)
    return fit(config, stats.mean, dt, method=method)._replace(tau=tau)


def predict_sensors(config: DMPConfig, params: DMPParams, n_steps: int, dt) -> jax.Array:
    """Expected sensor values F_des [n_steps, S] of a sensor DMP run on its own (no coupling).

    Args:
        config: static DMP settings.
        params: the sensor DMP.
        n_steps: number of samples (static).
        dt: integration step (s).
    """
    _check_config(config)
    return rollout(config, params, n_steps, dt).pos


def init_sensor_state(config: DMPConfig, params: DMPParams) -> DMPState:
    """Sensor-prediction state at the onset of a skill that starts from rest (``init_state``).

    The prediction at any instant is ``state.pos`` [S].
    """
    _check_config(config)
    check_params(config, params)
    return init_state(config, params)


def sensor_step(config: DMPConfig, params: DMPParams, state: DMPState, dt, *, tau=None):
    """Advance the sensor prediction one control cycle, in sync with the movement DMP.

    Args:
        config: static DMP settings.
        params: the sensor DMP.
        state: current state; ``state.pos`` [S] is the prediction F_des now.
        dt: control period (s).
        tau: optional [] the tau the movement DMP uses now (phase stopping, Sec. 3.5.1), so both
            advance along the same phase.

    Returns:
        The state one step later.
    """
    return step(config, params, state, dt, tau=tau)


def switch_sensor_dmp(
    config: DMPConfig, next_params: DMPParams, state: DMPState, *, carry_rate: bool = True
) -> tuple[DMPParams, DMPState]:
    """Start the next skill's sensor DMP from the current prediction (Sec. 5.4.2 switch rule).

    The next DMP's start x0 is set to the current predicted values ``state.pos``, so
    F_des (and with it zeta of Eq. 5.4, for a continuous measurement) does not jump at the
    switch; its phase restarts at 1 and it then converges to its own goal. With ``carry_rate``
    the rate of change of the prediction carries over too (``jaxasm.dmp.continue_state``, as for
    the movement DMP in Sec. 3.4); without it the prediction restarts from rest at that value.
    Jittable. Step the next skill with the *returned* params for the rest of its run (carry
    their ``start`` in a control loop's state): the ATS term -K (g - x0) s of Eq. (3.5) uses x0,
    and the stored start would pull the prediction back toward it.

    Args:
        config: static DMP settings (shared by both skills' sensor DMPs).
        next_params: the next skill's sensor DMP.
        state: the current skill's sensor state at the switch.
        carry_rate: carry the velocity of the prediction across the switch.

    Returns:
        (params with start = state.pos, the initial state of the next sensor DMP).
    """
    _check_config(config)
    check_params(config, next_params)
    check_shape("state.pos", state.pos, (config.n_dims,))
    params = next_params._replace(start=jnp.asarray(state.pos, next_params.start.dtype))
    if carry_rate:
        return params, continue_state(config, params, state)
    return params, init_state(config, params)


def predict_sequence(
    config: DMPConfig,
    params: list[DMPParams],
    n_steps: list[int],
    dt,
    *,
    continuous: bool = True,
) -> jax.Array:
    """Sensor predictions F_des over a sequence of skills, switched after ``n_steps[k]`` steps.

    ``continuous=True`` applies ``switch_sensor_dmp`` at every switch (the thesis's rule);
    ``continuous=False`` restarts each sensor DMP from its stored start (the naive sequencing
    whose prediction, and feedback term, jumps at every switch).

    Args:
        config: static DMP settings shared by the sensor DMPs.
        params: the skills' sensor DMPs, in execution order.
        n_steps: steps each one runs (static ints >= 1).
        dt: control period (s).
        continuous: switch rule (see above).

    Returns:
        [sum(n_steps), S] predictions; row i is the prediction used at control step i.
    """
    _check_config(config)
    if len(params) != len(n_steps) or not params:
        raise ValueError("params and n_steps must be non-empty lists of the same length")
    for k, n in enumerate(n_steps):
        check_int(f"n_steps[{k}]", n)
    check_positive_scalar("dt", dt)
    pieces, state = [], None
    for p, n in zip(params, n_steps):
        check_params(config, p)
        # An explicit initial state in both branches: one compiled rollout per segment length.
        first = init_state(config, p)
        if state is not None and continuous:
            p, first = switch_sensor_dmp(config, p, state)
        traj, state = rollout(config, p, n, dt, state=first, return_state=True)
        pieces.append(traj.pos)
    return jnp.concatenate(pieces)
