"""Canonical system Eq. (3.2), basis Eq. (3.4) and forcing term Eq. (3.3)/(4.1)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from jaxasm_testing import RTOL

from jaxasm.dmp import (
    DMPConfig,
    basis_activations,
    basis_centers_widths,
    forcing_basis,
    forcing_term,
    phase_at,
)


def test_phase_closed_form_matches_euler_integration_of_eq_3_2():
    cfg = DMPConfig(1, s_min=1e-3)
    tau, dt = 2.0, 1e-5
    t = np.arange(0, int(tau / dt) + 1) * dt
    s = np.empty_like(t)
    s[0] = 1.0
    for i in range(1, len(t)):  # tau s' = -alpha s, explicit Euler in float64
        s[i] = s[i - 1] - dt * cfg.alpha * s[i - 1] / tau
    ours = np.asarray(phase_at(cfg, jnp.asarray(t[::1000]), tau))
    np.testing.assert_allclose(ours, s[::1000], rtol=2e-3, atol=1e-7)


def test_phase_reaches_s_min_at_tau_for_any_tau():
    # Erratum: alpha = -ln(s_min), not -ln(s_min)/tau; then s(tau) = s_min whatever tau is.
    cfg = DMPConfig(1, s_min=1e-3)
    for tau in (0.5, 1.0, 4.0):
        assert float(phase_at(cfg, tau, tau)) == pytest.approx(1e-3, rel=1e-5)
    assert cfg.alpha == pytest.approx(-math.log(1e-3))


def test_centres_are_evenly_spaced_in_time_and_widths_from_spacing():
    cfg = DMPConfig(1, n_basis=7, width_scale=0.5)
    c, h = basis_centers_widths(cfg)
    times = -np.log(c) / cfg.alpha  # in units of tau
    np.testing.assert_allclose(np.diff(times), 1.0 / 6.0)
    np.testing.assert_allclose(h[:-1], 0.5 / np.diff(c) ** 2)
    assert h[-1] == h[-2]


def test_activations_match_eq_3_4(x64):
    cfg = DMPConfig(1, n_basis=5)
    c, h = basis_centers_widths(cfg)
    s = np.linspace(0.0, 1.0, 13)
    ref = np.exp(-h[None] * (s[:, None] - c[None]) ** 2)
    # float32 underflows exp(-100s) to 0: compare those with an absolute floor.
    out = basis_activations(cfg, jnp.asarray(s))
    np.testing.assert_allclose(out, ref, rtol=RTOL[x64], atol=1e-30)


def test_forcing_term_matches_eq_3_3_reference(x64, maybe_jit):
    cfg = DMPConfig(3, n_basis=9)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(3, 9)) * 50
    c, h = basis_centers_widths(cfg)
    for s in (1.0, 0.5, 0.02, 1e-3):
        psi = np.exp(-h * (s - c) ** 2)
        ref = (psi * w).sum(-1) * s / psi.sum()
        out = maybe_jit(lambda w, s: forcing_term(cfg, w, s))(jnp.asarray(w), jnp.asarray(s))
        np.testing.assert_allclose(out, ref, rtol=RTOL[x64] * 10, atol=1e-12)


def test_basis_vector_with_unit_weights_is_the_phase():
    # sum_i psi_i s / sum_i psi_i = s: the normalised basis of Eq. (4.1) is a partition of unity.
    cfg = DMPConfig(1, n_basis=25)
    s = jnp.linspace(0.0, 1.0, 50)
    np.testing.assert_allclose(forcing_basis(cfg, s).sum(-1), s, rtol=1e-5, atol=1e-7)
