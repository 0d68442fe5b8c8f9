"""Static settings and state of PI² (Table 4.1)."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import numpy as np

from jaxasm.dmp.config import DMPConfig, DMPParams


@dataclasses.dataclass(frozen=True)
class PI2Config:
    """Hyper-parameters of PI² for one DMP (hashable; a static argument).

    Attributes:
        dmp: the DMP's static settings (its basis defines g_t of Eq. 4.1).
        n_steps: time steps T of a rollout; with ``dt`` they fix the phases s_t, hence g_t.
        dt: integration step in seconds.
        n_rollouts: K noisy rollouts per update (Step 1).
        noise_std: exploration standard deviation of the weights, one per DMP dimension (the
            diagonal of Sigma_eps), in the units of theta.
        noise_decay: factor applied to the exploration std after every update (1 = constant).
        noise_floor: optional lower bound per dimension the decayed std never crosses.
        control_cost: R of Eq. (4.3), a scalar (R = r I) or one value per basis function
            (diagonal R); 0 disables the control cost.
        sensitivity: h in P = exp(-h (S - min S) / (max S - min S)) (Table 4.1, Step 2.2).
    """

    dmp: DMPConfig
    n_steps: int
    dt: float
    n_rollouts: int = 10
    noise_std: tuple[float, ...] = (1.0,)
    noise_decay: float = 1.0
    noise_floor: tuple[float, ...] | None = None
    control_cost: float | tuple[float, ...] = 0.0
    sensitivity: float = 10.0

    def __post_init__(self):
        if not isinstance(self.dmp, DMPConfig):
            raise ValueError(f"dmp must be a DMPConfig, got {type(self.dmp).__name__}")
        for name in ("n_steps", "n_rollouts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.n_rollouts < 2:
            raise ValueError(f"n_rollouts must be at least 2, got {self.n_rollouts}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt!r}")
        std = np.asarray(self.noise_std, float)
        if std.shape != (self.dmp.n_dims,) or not np.all(np.isfinite(std) & (std >= 0)):
            raise ValueError(
                f"noise_std must be {self.dmp.n_dims} non-negative values (one per DMP "
                f"dimension), got {self.noise_std!r}"
            )
        if not 0 < self.noise_decay <= 1:
            raise ValueError(f"noise_decay must lie in (0, 1], got {self.noise_decay!r}")
        if self.noise_floor is not None:
            floor = np.asarray(self.noise_floor, float)
            if floor.shape != std.shape or np.any(floor < 0) or np.any(floor > std):
                raise ValueError(
                    f"noise_floor must be {self.dmp.n_dims} values in [0, noise_std], got "
                    f"{self.noise_floor!r}"
                )
        r = np.asarray(self.control_cost, float)
        bad = np.any(r < 0) if r.ndim == 0 else np.any(r <= 0)  # a diagonal R is inverted in M_t
        if r.shape not in ((), (self.dmp.n_basis,)) or bad or not np.all(np.isfinite(r)):
            raise ValueError(
                f"control_cost must be a non-negative scalar or {self.dmp.n_basis} positive "
                f"values, got {self.control_cost!r}"
            )
        if not (np.isfinite(self.sensitivity) and self.sensitivity > 0):
            raise ValueError(f"sensitivity must be positive, got {self.sensitivity!r}")

    def check_horizon(self, n_steps: int, dt: float) -> None:
        """Raise ``ValueError`` unless this config's ``n_steps``/``dt`` are a task's (its g_t)."""
        if self.n_steps != n_steps or not math.isclose(self.dt, dt):
            raise ValueError(
                f"config (n_steps={self.n_steps}, dt={self.dt}) must match the task "
                f"(n_steps={n_steps}, dt={dt})"
            )


class PI2State(NamedTuple):
    """What PI² carries between updates (a pytree; no PRNG key: pass keys to ``sample``).

    Attributes:
        params: the current noise-free policy (``DMPParams``, weights [n_dims, n_basis]).
        noise_std: [n_dims] current exploration std (decayed, floored).
        n_updates: [] int32 number of updates so far.
    """

    params: DMPParams
    noise_std: jax.Array
    n_updates: jax.Array


class PI2Info(NamedTuple):
    """Diagnostics of one update.

    Attributes:
        n_valid: [] number of rollouts whose costs were finite (and not masked out).
        probabilities: [K, T] P(tau_{k,t}) of Step 2.2 (0 for excluded rollouts).
        cost_to_go: [K, T] S(tau_{k,t}) of Step 2.1 (inf for excluded rollouts).
    """

    n_valid: jax.Array
    probabilities: jax.Array
    cost_to_go: jax.Array
