"""Gaussian-process task-error models for kinematic calibration (thesis Ch. 6).

Notation, written once (Sec. 6.1.1):
    theta [n, d]    training inputs (joint angles), one row per configuration
    y [n] / [n, m]  targets: the residual pose error per task variable (x, y, z, roll, pitch, yaw)
    k(a, b)         sigma_f^2 exp(-1/2 (a - b)^T W (a - b)), W = diag(l^-2) (SE-ARD kernel)
    K_y             K(theta, theta) + sigma_n^2 I;  alpha = K_y^-1 y
    f(x*)           k(theta, x*)^T alpha, Eq. (6.1): zero far from the data (Sec. 6.2.2)

Outputs are independent GPs (one per column of y), fitted together as one vmapped program.
Poses and rigid transforms are ``RigidTransform(quat, translation)``: Hamilton unit quaternions
``[w, x, y, z]`` (as in ``jaxasm.dmp``) [..., 4] and translations in metres [..., 3], acting as
p -> R(q) p + t; ``compose(a, b)`` is H_a H_b. A pose error is the 6-vector
``[dp, rotvec]`` (metres, radians; the rotation vector's components are the small-angle roll,
pitch, yaw about x, y, z) that the six GPs learn.

    model = fit(theta, dx, key=key)            # hyperparameters by marginal likelihood (L-BFGS)
    mean, var = predict(model, theta_star)     # [n*, m] each; var is the latent variance
    H, info = fit_fixed_transform(fk_poses, observed)    # systematic offset, Sec. 6.2.1 / 6.3.1
    X, Y, info = fit_two_transforms(fk, sensed, target)  # the alternating head variant, 6.2.1
    idx = select_configurations(key, pool, 150)          # training configurations, Sec. 6.1.2
"""

from jaxasm.gp.kernel import kernel_matrix, kernel_row, se_kernel
from jaxasm.gp.kmeans import kmeans, nearest_points, select_configurations
from jaxasm.gp.linalg import cho_inverse, cholesky_with_jitter
from jaxasm.gp.regression import (
    DEFAULT_RESTARTS,
    JITTER,
    FitInfo,
    GPHyperparameters,
    GPModel,
    condition,
    fit,
    log_marginal_likelihood,
    neg_log_marginal_likelihood,
    optimize_hyperparameters,
    predict,
    predict_mean_point,
    predict_point,
)
from jaxasm.gp.transform import (
    LMInfo,
    RigidTransform,
    apply_correction,
    compose,
    exp_delta,
    fit_fixed_transform,
    fit_two_transforms,
    identity,
    inverse,
    pose_error,
    transform_points,
)

__all__ = [
    "DEFAULT_RESTARTS",
    "JITTER",
    "FitInfo",
    "GPHyperparameters",
    "GPModel",
    "LMInfo",
    "RigidTransform",
    "apply_correction",
    "cho_inverse",
    "cholesky_with_jitter",
    "compose",
    "condition",
    "exp_delta",
    "fit",
    "fit_fixed_transform",
    "fit_two_transforms",
    "identity",
    "inverse",
    "kernel_matrix",
    "kmeans",
    "kernel_row",
    "log_marginal_likelihood",
    "nearest_points",
    "neg_log_marginal_likelihood",
    "optimize_hyperparameters",
    "pose_error",
    "predict",
    "predict_mean_point",
    "predict_point",
    "se_kernel",
    "select_configurations",
    "transform_points",
]
