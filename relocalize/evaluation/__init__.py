"""Evaluation: ATE/RPE with evo's definitions, planar Umeyama, NEES/NIS with χ² bounds, kidnap recovery,
per-frame errors against ground truth under one gap rule, and where a test route meets the training data.

numpy and scipy only. The main entry points are re-exported here.
"""

from __future__ import annotations

from relocalize.evaluation.alignment import Alignment, UmeyamaResult, align_se2, is_plane_flip, umeyama
from relocalize.evaluation.association import DEFAULT_MAX_TIME_DIFF_US, Association, associate
from relocalize.evaluation.consistency import (
    ConsistencyResult,
    chi2_mean_bounds,
    measurement_nis,
    nees,
    nis,
    pose_error_world,
)
from relocalize.evaluation.coverage import (
    DEFAULT_MAX_GROUNDTRUTH_GAP_US,
    ReferenceCoverage,
    reference_at,
    reference_coverage,
)
from relocalize.evaluation.errors import NOT_SCORED_REASONS, FrameErrors, frame_errors
from relocalize.evaluation.metrics import (
    EvaluationConfig,
    MetricResult,
    RpeDelta,
    TrajectoryEvaluation,
    ape,
    ape_errors,
    evaluate_trajectory,
    pair_indices,
    rpe,
    rpe_errors,
)
from relocalize.evaluation.overlap import covered_by_training, posenet_overlap
from relocalize.evaluation.recovery import (
    DetectionResult,
    EventRecovery,
    RecoveryResult,
    kidnap_detections,
    recovery_after_events,
)
from relocalize.evaluation.statistics import Statistics, compute_statistics

__all__ = [
    "DEFAULT_MAX_GROUNDTRUTH_GAP_US",
    "DEFAULT_MAX_TIME_DIFF_US",
    "NOT_SCORED_REASONS",
    "Alignment",
    "Association",
    "ConsistencyResult",
    "DetectionResult",
    "EvaluationConfig",
    "EventRecovery",
    "FrameErrors",
    "MetricResult",
    "RecoveryResult",
    "ReferenceCoverage",
    "RpeDelta",
    "Statistics",
    "TrajectoryEvaluation",
    "UmeyamaResult",
    "align_se2",
    "ape",
    "ape_errors",
    "associate",
    "chi2_mean_bounds",
    "compute_statistics",
    "covered_by_training",
    "evaluate_trajectory",
    "frame_errors",
    "is_plane_flip",
    "kidnap_detections",
    "measurement_nis",
    "nees",
    "nis",
    "pair_indices",
    "pose_error_world",
    "posenet_overlap",
    "recovery_after_events",
    "reference_at",
    "reference_coverage",
    "rpe",
    "rpe_errors",
    "umeyama",
]
