"""Static DMP configuration and the pytrees that carry a DMP's learnable parameters and state."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax

FORMULATIONS = ("ats", "bts", "bts_amplitude")


@dataclasses.dataclass(frozen=True)
class DMPConfig:
    """Static settings of an n-dimensional DMP (everything that fixes a shape or a branch).

    Hashable, so it is passed to jitted functions as a static argument.

    Attributes:
        n_dims: number of transformation systems sharing one canonical system (Sec. 3.4, Fig. 3.4).
        n_basis: number of Gaussian basis functions psi_i per dimension, Eq. (3.4).
        formulation: ``"ats"`` for the anthropomorphic transformation system Eq. (3.5),
            ``"bts"`` for the basic one Eq. (3.1) (forcing term scaled by g - x0),
            ``"bts_amplitude"`` for the fixed-amplitude variant of Sec. 3.6 (forcing term scaled
            by the demonstration's amplitude A = max x - min x, in ``DMPParams.amplitude``).
        K: spring constant of the transformation system.
        D: damping; ``None`` means critical damping D = 2 sqrt(K).
        s_min: phase value reached at t = tau; alpha = -ln(s_min) (erratum: the footnote to
            Eq. 3.4 divides by tau).
        width_scale: basis bandwidths are h_i = width_scale / (c_{i+1} - c_i)^2; the default
            4 ln 2 makes neighbouring kernels cross at half height (wider kernels blur the
            independent local models of LWR: reproduction error grows about threefold at 1.0).
        alpha_g: rate of the goal filter Eq. (3.8)/(3.9); ``None`` lets the goal jump.
        alpha_f: rate of the forcing-term filter Eq. (3.10); ``None`` disables it.
        alpha_tau, beta_tau: gains of the second-order tau filter Eq. (3.11); ``None`` disables it.
        regularization: added to each LWR denominator (and the ridge normal equations) so fits stay
            finite when a kernel sees (almost) no samples.
    """

    n_dims: int
    n_basis: int = 25
    formulation: str = "ats"
    K: float = 156.25
    D: float | None = None
    s_min: float = 1e-3
    width_scale: float = 4.0 * math.log(2.0)
    alpha_g: float | None = None
    alpha_f: float | None = None
    alpha_tau: float | None = None
    beta_tau: float | None = None
    regularization: float = 1e-10

    def __post_init__(self):
        if not isinstance(self.n_dims, int) or self.n_dims < 1:
            raise ValueError(f"n_dims must be a positive int, got {self.n_dims!r}")
        if not isinstance(self.n_basis, int) or self.n_basis < 1:
            raise ValueError(f"n_basis must be a positive int, got {self.n_basis!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {self.formulation!r}")
        if not self.K > 0:
            raise ValueError(f"K must be positive, got {self.K!r}")
        if self.D is not None and not self.D > 0:
            raise ValueError(f"D must be positive, got {self.D!r}")
        if not 0.0 < self.s_min < 1.0:
            raise ValueError(f"s_min must lie in (0, 1), got {self.s_min!r}")
        if not self.width_scale > 0:
            raise ValueError(f"width_scale must be positive, got {self.width_scale!r}")
        for name in ("alpha_g", "alpha_f", "alpha_tau", "beta_tau"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive or None, got {value!r}")
        if (self.alpha_tau is None) != (self.beta_tau is None):
            raise ValueError("alpha_tau and beta_tau must be given together (Eq. 3.11)")
        if not self.regularization >= 0:
            raise ValueError(f"regularization must be non-negative, got {self.regularization!r}")

    @property
    def damping(self) -> float:
        """D, critical damping 2 sqrt(K) unless set."""
        return 2.0 * math.sqrt(self.K) if self.D is None else float(self.D)

    @property
    def alpha(self) -> float:
        """Canonical-system rate alpha = -ln(s_min), so that s(tau) = s_min (Eq. 3.2)."""
        return -math.log(self.s_min)


class DMPParams(NamedTuple):
    """Learnable parameters of one DMP (a pytree; vmap over a leading batch axis of every leaf).

    Attributes:
        weights: [n_dims, n_basis] forcing-term weights theta of Eq. (3.3).
        start: [n_dims] start x0.
        goal: [n_dims] goal g.
        tau: [] temporal scaling in seconds (the demonstration's duration after ``fit``).
        amplitude: [n_dims] fixed forcing-term scale A of Sec. 3.6 (``"bts_amplitude"`` only).
    """

    weights: jax.Array
    start: jax.Array
    goal: jax.Array
    tau: jax.Array
    amplitude: jax.Array | None = None


class DMPState(NamedTuple):
    """Integration state of one DMP, carried through ``step``.

    Attributes:
        pos: [n_dims] position x.
        vel: [n_dims] scaled velocity v = tau * xdot of Eq. (3.1)/(3.5).
        phase: [] canonical-system phase s of Eq. (3.2).
        goal: [n_dims] goal g seen by the transformation system (the filtered goal of Eq. 3.8).
        forcing: [n_dims] forcing value of the previous step, the state of the filter Eq. (3.10).
        tau: [] current temporal scaling (the state of the filter Eq. 3.11).
        tau_dot: [] time derivative of tau (Eq. 3.11).
    """

    pos: jax.Array
    vel: jax.Array
    phase: jax.Array
    goal: jax.Array
    forcing: jax.Array
    tau: jax.Array
    tau_dot: jax.Array


class Trajectory(NamedTuple):
    """A DMP rollout, one row per integration step.

    Attributes:
        pos: [n_steps, n_dims] positions x (``pos[0] == params.start``).
        vel: [n_steps, n_dims] velocities xdot (not tau-scaled).
        acc: [n_steps, n_dims] accelerations xddot.
        phase: [n_steps] canonical-system phase s.
    """

    pos: jax.Array
    vel: jax.Array
    acc: jax.Array
    phase: jax.Array
