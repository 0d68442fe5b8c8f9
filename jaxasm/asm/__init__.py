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
``mean, std, m2 [T, S]``. Functions handle one trace or sample; ``jax.vmap`` batches them
(``detect_failures`` is Table 5.1's test of a batch [N, T, S], one compile for every rule, and
``detection_rates`` scores it against the outcomes: recall, false positives, detection time).

ASMs in the loop (Sec. 5.4-5.5): ``features`` (virtual features of Tab. 5.19), ``sensor_dmp``
(expected sensor trajectories as DMPs, the acquisition of Fig. 5.12, the switch rule that keeps
the Eq. 5.4 feedback continuous), ``sequencing`` (online successor selection by initial sensor
signatures, Sec. 5.4.4) and ``graph`` (the manipulation graph of Sec. 5.5.3).
"""

from jaxasm.asm.align import align_trace
from jaxasm.asm.detection import (
    DetectorState,
    critical_value,
    detect_failure,
    detect_failures,
    detection_rates,
    detector_step,
    failure_condition,
    init_detector,
    out_of_band,
    z_scores,
)
from jaxasm.asm.features import (
    Frame,
    ObjectShape,
    feature_names,
    frame_velocities,
    hand_object_features,
    point_distances,
    relative_pose,
    relative_velocity,
)
from jaxasm.asm.graph import (
    GraphDecision,
    GraphMasks,
    GraphState,
    ManipulationGraph,
    graph_step,
    init_graph_state,
    valid_successors,
)
from jaxasm.asm.likelihood import (
    SkillMatch,
    learn_threshold,
    most_likely,
    negative_log_likelihood,
    trace_nll,
    window_nll,
)
from jaxasm.asm.sensor_dmp import (
    fit_sensor_dmp,
    gather_statistics,
    init_sensor_state,
    predict_sensors,
    predict_sequence,
    sensor_step,
    switch_sensor_dmp,
    update_sensor_dmp,
)
from jaxasm.asm.sequencing import (
    SelectorConfig,
    SelectorState,
    Signatures,
    best_step_scores,
    init_selector,
    initial_signature,
    phase_progress,
    push_window,
    select_candidate,
    selector_step,
    signature_scores,
    stack_signatures,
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
    "Frame",
    "GraphDecision",
    "GraphMasks",
    "GraphState",
    "ManipulationGraph",
    "ObjectShape",
    "SelectorConfig",
    "SelectorState",
    "SensorStatistics",
    "Signatures",
    "SkillMatch",
    "align_trace",
    "best_step_scores",
    "critical_value",
    "detect_failure",
    "detect_failures",
    "detection_rates",
    "detector_step",
    "failure_condition",
    "feature_names",
    "fit_sensor_dmp",
    "fit_statistics",
    "frame_velocities",
    "gather_statistics",
    "graph_step",
    "hand_object_features",
    "init_detector",
    "init_graph_state",
    "init_selector",
    "init_sensor_state",
    "init_statistics",
    "initial_signature",
    "learn_threshold",
    "merge_statistics",
    "most_likely",
    "negative_log_likelihood",
    "out_of_band",
    "phase_progress",
    "point_distances",
    "predict_sensors",
    "predict_sequence",
    "push_window",
    "relative_pose",
    "relative_velocity",
    "select_candidate",
    "selector_step",
    "sensor_step",
    "signature_scores",
    "stack_signatures",
    "switch_sensor_dmp",
    "trace_nll",
    "trial_weights",
    "update_sensor_dmp",
    "update_statistics",
    "valid_successors",
    "window_nll",
    "z_scores",
]
