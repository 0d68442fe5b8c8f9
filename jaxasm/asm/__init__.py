"""Associative skill memories: sensor statistics, failure detection, skill matching (thesis Ch. 5).

Notation, written once (Sec. 5.2, Table 5.1, Eq. 5.11):
    x_ts       aligned sensor value of signal s at step t (``align_trace``: T = 100 samples,
               phase-aligned with the DMP that produced them)
    phi, phi_c trial cost and critical cost; a trial succeeds when phi < phi_c
    w          trial weight (phi_c - phi) / phi_c of a successful trial, 0 otherwise
    mu, sigma  weighted mean and weighted population std per (t, s), sigma floored
    z          (x - mu) / sigma; z_c = Phi^-1(1 - c/2) = -Phi^-1(c/2), c the significance level
    n, m       failure when more than m signals have each had |z| > z_c for n consecutive steps

Shapes: traces ``[N, T, S]``, one trace ``[T, S]``, one sample ``[S]``; ``SensorStatistics`` holds
``mean, std, m2 [T, S]``. Functions handle one trace or sample; ``jax.vmap`` batches them.
"""

from jaxasm.asm.align import align_trace
from jaxasm.asm.detection import (
    DetectorState,
    critical_value,
    detect_failure,
    detector_step,
    failure_condition,
    init_detector,
    out_of_band,
    z_scores,
)
from jaxasm.asm.likelihood import (
    SkillMatch,
    learn_threshold,
    most_likely,
    negative_log_likelihood,
    trace_nll,
    window_nll,
)
from jaxasm.asm.statistics import (
    SensorStatistics,
    fit_statistics,
    init_statistics,
    merge_statistics,
    trial_weights,
    update_statistics,
)

__all__ = [
    "DetectorState",
    "SensorStatistics",
    "SkillMatch",
    "align_trace",
    "critical_value",
    "detect_failure",
    "detector_step",
    "failure_condition",
    "fit_statistics",
    "init_detector",
    "init_statistics",
    "learn_threshold",
    "merge_statistics",
    "most_likely",
    "negative_log_likelihood",
    "out_of_band",
    "trace_nll",
    "trial_weights",
    "update_statistics",
    "window_nll",
    "z_scores",
]
