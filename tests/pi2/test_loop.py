"""pi2.run: the loop's learning curve and its progress lines (elapsed time and ETA)."""

import re

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm import pi2
from jaxasm.dmp import DMPConfig, DMPParams

T, D, B, K = 20, 1, 4, 6


def test_run_prints_elapsed_time_and_eta_per_update(capsys):
    config = pi2.PI2Config(dmp=DMPConfig(D, n_basis=B), n_steps=T, dt=0.05, n_rollouts=K)
    params = DMPParams(jnp.ones((D, B)), jnp.zeros(D), jnp.ones(D), jnp.asarray(1.0))

    def rollouts(noisy):  # cost: squared weights, at the last step
        cost = jnp.sum(noisy.weights**2, axis=(1, 2))
        return jnp.zeros((K, T)).at[:, -1].set(cost), jnp.ones(K, bool)

    state, curve = pi2.run(
        config, pi2.init(config, params), jax.random.key(0), rollouts, 3, progress=True
    )
    assert curve.cost.shape == (4,) and np.all(np.isfinite(curve.cost))
    lines = [line for line in capsys.readouterr().err.splitlines() if "PI2 update" in line]
    assert len(lines) == 3
    pattern = r"PI2 update +(\d)/3: cost .* \[(\d+\.\d)s, ETA (\d+\.\d)s\]$"
    parsed = [re.search(pattern, line) for line in lines]
    assert all(parsed), lines
    assert [int(m.group(1)) for m in parsed] == [1, 2, 3]
    assert float(parsed[-1].group(3)) == 0.0  # nothing left after the last update
