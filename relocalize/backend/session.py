"""What the back end keeps of the whole session: the per-frame results as they are reported
(:class:`FrameLog`), and the whole-session graph with its final smoothing (:class:`SessionGraph`).

Every factor that entered the online smoother is also kept in the whole-session graph (less those a
recovery takes back: a refuted prior, a retracted declaration's track); at the end one Levenberg–Marquardt
solve of that graph, started from the online estimates, gives the smoothed trajectory at every frame.
Multimodal measurements are re-chosen at its solution and the solve repeated until no choice changes
(:mod:`~relocalize.backend.mixtures`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend.factors import pose2, pose_array
from relocalize.backend.mixtures import MAX_SMOOTHING_ROUNDS, PlacedTerm, TermGraph, rechoose
from relocalize.backend.strategies import BackendConfig
from relocalize.errors import SolverError

FloatArray = NDArray[np.float64]


@dataclass
class FrameLog:
    """Per-frame results, appended as frames arrive (one entry per frame in each list).

    Attributes:
        utime: µs.
        pose: (3,) online estimate (NaN before the first estimate).
        covariance: (3, 3) its marginal, world axes.
        status: the measurement's status (types.MEASUREMENT_STATUSES).
        nis: the measurement's squared Mahalanobis innovation (NaN without one).
        dimension: its dimension (3, 2; 0 without a measurement).
        mode: the measurement's mode the online estimate used (0 for a single-mode one; −1: none).
    """

    utime: list[int] = field(default_factory=list)
    pose: list[FloatArray] = field(default_factory=list)
    covariance: list[FloatArray] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    nis: list[float] = field(default_factory=list)
    dimension: list[int] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)


class SessionGraph:
    """The whole-session graph, the initial value of every pose, and the final smoothing.

    Attributes:
        factors: every factor kept (slots of removed ones are empty).
        values: each pose's initial value as it entered the online smoother.
        smoothing_start: initial values of the final smoothing that differ from the online estimates
            (a retraction's restored track), by frame.
        terms: the multimodal measurements among the factors, by slot.
        rounds: solves the last final smoothing took (more than one when a mixture's choice changed).
    """

    def __init__(self) -> None:
        self.factors = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.smoothing_start: dict[int, FloatArray] = {}
        self.terms: dict[int, PlacedTerm] = {}
        self.rounds = 0

    def push_back(self, graph: TermGraph | gtsam.NonlinearFactorGraph) -> None:
        """Append factors (and record the mixture terms among them)."""
        if isinstance(graph, TermGraph):
            offset = self.size()
            for i, term, mode in graph.terms:
                self.terms[offset + i] = PlacedTerm(term, offset + i, mode)
            graph = graph.graph
        self.factors.push_back(graph)

    def size(self) -> int:
        """The number of factor slots (removed ones included): the index the next factor gets."""
        return int(self.factors.size())

    def remove(self, slots: Iterable[int]) -> None:
        """Take back the factors in these slots."""
        for slot in slots:
            self.factors.remove(slot)
            self.terms.pop(slot, None)

    def copy(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Copies of the factors and the initial values."""
        return gtsam.NonlinearFactorGraph(self.factors), gtsam.Values(self.values)

    def smooth(self, online_pose: list[FloatArray], config: BackendConfig) -> FloatArray:
        """Levenberg–Marquardt on every factor kept, from the online estimates (``online_pose``, one per
        frame; a pose without an estimate starts from its initial value); (N, 3) poses.

        Raises:
            SolverError: GTSAM failed.
        """
        n = len(online_pose)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(config.final_max_iterations)
        params.setRelativeErrorTol(config.final_relative_error_tol)
        params.setAbsoluteErrorTol(0.0)
        initial = gtsam.Values()
        for k in range(n):
            pose = self.smoothing_start.get(k, online_pose[k])
            initial.insert(X(k), pose2(pose) if np.all(np.isfinite(pose)) else self.values.atPose2(X(k)))
        values = initial
        self.rounds = 0
        while True:
            try:
                values = gtsam.LevenbergMarquardtOptimizer(self.factors, values, params).optimize()
            except RuntimeError as e:
                raise SolverError(f"final smoothing of {n} frames failed: {e}") from None
            self.rounds += 1
            out = np.empty((n, 3))
            for k in range(n):
                out[k] = pose_array(values.atPose2(X(k)))
            placed = list(self.terms.values())
            changed = rechoose(placed, out[[p.term.frame for p in placed]]) if placed else []
            if not changed or self.rounds >= MAX_SMOOTHING_ROUNDS:
                return out
            for p, mode in changed:
                self.factors.replace(p.index, p.term.factor(mode))
                p.mode = mode
