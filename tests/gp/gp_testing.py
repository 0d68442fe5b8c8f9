"""Independent float64 NumPy GP reference and data generator shared by the GP tests."""

import math

import numpy as np


def numpy_gp(x, y, signal_variance, noise_variance, length_scales, x_star):
    """Zero-mean SE-ARD GP in float64 NumPy, from differences and np.linalg.solve.

    Returns:
        (log marginal likelihood, mean [n*], latent variance [n*]).
    """
    x, y, x_star = (np.asarray(a, np.float64) for a in (x, y, x_star))
    ls = np.asarray(length_scales, np.float64)

    def k(a, b):
        d = (a[:, None, :] - b[None, :, :]) / ls
        return signal_variance * np.exp(-0.5 * np.sum(d * d, axis=-1))

    n = x.shape[0]
    ky = k(x, x) + noise_variance * np.eye(n)
    alpha = np.linalg.solve(ky, y)
    _, logdet = np.linalg.slogdet(ky)
    lml = -0.5 * y @ alpha - 0.5 * logdet - 0.5 * n * math.log(2 * math.pi)
    ks = k(x_star, x)
    mean = ks @ alpha
    var = signal_variance - np.sum(ks * np.linalg.solve(ky, ks.T).T, axis=1)
    return lml, mean, var


def smooth_data(n, d=3, m=2, noise=0.05, seed=0):
    """x [n, d] uniform in [-1, 1]; y [n, m] smooth functions of x plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (n, d))
    w = rng.normal(size=(m, d)) * np.linspace(0.5, 1.5, d)
    y = np.sin(x @ w.T + rng.uniform(0, 2 * np.pi, m)) + noise * rng.normal(size=(n, m))
    return x, y
