"""Bad input gets a ValueError naming the argument, before any tracing."""

import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import min_jerk

from jaxasm.dmp import DMPConfig, DMPParams, fit, rollout, rollout_batch

CFG = DMPConfig(2, n_basis=5)
DEMO = min_jerk([0.0, 0.0], [1.0, 1.0], 30)[0]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_dims=0), "n_dims"),
        (dict(n_dims=2, n_basis=0), "n_basis"),
        (dict(n_dims=2, formulation="dmp"), "formulation"),
        (dict(n_dims=2, K=-1.0), "K must be positive"),
        (dict(n_dims=2, s_min=1.5), "s_min"),
        (dict(n_dims=2, alpha_g=0.0), "alpha_g"),
        (dict(n_dims=2, alpha_tau=1.0), "alpha_tau and beta_tau"),
    ],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DMPConfig(**kwargs)


@pytest.mark.parametrize(
    "positions, dt, match",
    [
        (np.where(np.arange(30)[:, None] == 5, np.nan, DEMO), 0.01, "positions contains NaN"),
        (np.where(np.arange(30)[:, None] == 5, np.inf, DEMO), 0.01, "positions contains NaN"),
        (DEMO[:2], 0.01, "at least 3 samples"),
        (DEMO[:, :1], 0.01, r"positions must have shape \[\*, 2\]"),
        (DEMO[0], 0.01, r"positions must have shape"),
        (DEMO, 0.0, "dt must be a positive"),
        (DEMO, -0.1, "dt must be a positive"),
        (DEMO, float("nan"), "dt must be a positive"),
    ],
)
def test_bad_demonstration(positions, dt, match):
    with pytest.raises(ValueError, match=match):
        fit(CFG, positions, dt)


def test_bad_fit_options():
    with pytest.raises(ValueError, match="method"):
        fit(CFG, DEMO, 0.01, method="gmr")
    with pytest.raises(ValueError, match="velocities must have shape"):
        fit(CFG, DEMO, 0.01, velocities=DEMO[:10])


def test_bad_rollout_arguments():
    params = fit(CFG, DEMO, 0.01)
    with pytest.raises(ValueError, match="params.tau must be a positive"):
        rollout(CFG, params._replace(tau=jnp.asarray(-1.0)), 10, 0.01)
    with pytest.raises(ValueError, match=r"params.weights must have shape \[2, 5\]"):
        rollout(CFG, params._replace(weights=jnp.zeros((2, 6))), 10, 0.01)
    with pytest.raises(ValueError, match="n_steps"):
        rollout(CFG, params, 0, 0.01)
    with pytest.raises(ValueError, match="dt must be a positive"):
        rollout(CFG, params, 10, 0.0)
    with pytest.raises(ValueError, match=r"goal_schedule must have shape \[10, 2\]"):
        rollout(CFG, params, 10, 0.01, goal_schedule=jnp.zeros((9, 2)))
    with pytest.raises(ValueError, match="bts_amplitude"):
        rollout(DMPConfig(2, n_basis=5, formulation="bts_amplitude"), params, 10, 0.01)
    batch = DMPParams(jnp.zeros((3, 2, 5)), jnp.zeros((3, 2)), jnp.zeros((4, 2)), 1.0)
    with pytest.raises(ValueError, match=r"params.goal must have shape \[3, 2\]"):
        rollout_batch(CFG, batch, 10, 0.01)
    with pytest.raises(ValueError, match=r"params.weights must have shape \[batch, 2, 5\]"):
        rollout_batch(CFG, params, 10, 0.01)
