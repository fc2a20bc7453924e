"""The back end: an online incremental smoother fed one measurement frame at a time, and a final
whole-session smoothing. :class:`Backend` drives the parts, each in its own module:

- :mod:`~relocalize.backend.measurement`: innovation, χ² gate, robust kernel, a frame's factors;
- :mod:`~relocalize.backend.online`: the incremental smoother (fixed-lag or iSAM2) and its re-anchoring;
- :mod:`~relocalize.backend.session`: the per-frame results and the whole-session graph with the final
  smoothing;
- :mod:`~relocalize.backend.alignment`: the odometry-to-measurements fit of the global initialization
  (``--prior none``), shared with the kidnap detector (:mod:`~relocalize.backend.kidnap`);
- :mod:`~relocalize.backend.recovery`: a provisional kidnap declaration's abandoned track and its
  restoration on a retraction.

One ``gtsam.Pose2`` key ``X(k)`` per measurement frame k. Each frame brings the relative pose from the
previous frame (a between factor, covariance on the end pose's axes) and optionally an absolute
measurement (a full-pose prior with its world-axes covariance rotated into the measured pose's axes, or
a world-axes position-only prior). Before a measurement becomes a factor its innovation is computed
against the predicted pose (previous estimate ∘ relative pose, covariance propagated with GTSAM's
composition Jacobian); χ² gating rejects it when its Mahalanobis distance exceeds the gate, with the
measurement's own dimension (3 or 2). The innovation's squared Mahalanobis distance is the NIS.

Online: ``gtsam.IncrementalFixedLagSmoother`` (or plain iSAM2), fed only the new factors and the new
value each update, each pose's between factor in the same update as the pose; after each update the
newest pose's estimate and marginal covariance (read on body axes, rotated to world axes). Work per
update is bounded by the lag; while an uninformative initial heading is still unobservable the window
is held open (bounded by ``hold_max_frames``) so that no frame is marginalized at an undetermined
linearization point.

Offline: every factor that entered the online smoother is also kept in one whole-session graph; at the
end a Levenberg–Marquardt solve of that graph, started from the online estimates, gives the smoothed
trajectory at every frame.

GTSAM failures: inputs are checked first (finite, PSD covariances); an update that still fails with a
GTSAM error is retried once on a fresh smoother (QR factorization) re-anchored at the previous
estimate and marginal (counted as a recovery); if that fails too,
:class:`~relocalize.errors.SolverError` names the frame and utime.
"""

from __future__ import annotations

import logging
import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.alignment import PendingFrame, fit_alignment, odometry_chain
from relocalize.backend.factors import (
    between_factor,
    checked_covariance,
    checked_pose,
    pose2,
    pose_prior_factor,
    position_prior_factor,
)
from relocalize.backend.kidnap import FrameModes, KidnapDeclaration, KidnapDetector
from relocalize.backend.measurement import MeasurementModel, checked_modes
from relocalize.backend.mixtures import TermGraph
from relocalize.backend.online import OnlineSmoother, anchor_seed
from relocalize.backend.recovery import AbandonedTrack
from relocalize.backend.results import BackendCounts, BackendResult, InitialPrior
from relocalize.backend.session import FrameLog, SessionGraph
from relocalize.backend.strategies import BackendConfig
from relocalize.errors import ConfigError, DataError, SolverError
from relocalize.geometry import compose

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

_NAN3 = np.full(3, np.nan)
_NAN33 = np.full((3, 3), np.nan)
Modes = FrameModes | None


class Backend:
    """The online smoother plus the whole-session graph, fed one frame at a time.

    Args:
        config: a resolved config (:func:`~relocalize.backend.strategies.resolve_backend`).
        prior: the prior on the first frame, or None for a global localization from the first
            ``config.init_window`` mutually consistent measurements.
    """

    def __init__(self, config: BackendConfig, prior: InitialPrior | None) -> None:
        if config.kernel is None or config.gate is None or config.gate_probability is None:
            raise ConfigError("Backend needs a resolved BackendConfig (see resolve_backend)")
        self.config = config
        self.prior = prior
        self._model = MeasurementModel(config)
        self.kernel = self._model.kernel
        self._online = OnlineSmoother(config)
        self._session = SessionGraph()
        self._frames = FrameLog()
        self._pending: list[PendingFrame] = []
        self._pending_modes: dict[int, FrameModes] = {}
        self.counts = BackendCounts()
        self._last_pose: FloatArray | None = None
        self._last_covariance_body: FloatArray | None = None
        self._detector = KidnapDetector(config.kidnap) if config.detect_kidnaps else None
        # Indices of the initial prior's factors in the whole-session graph, and the measurement factors
        # the gate rejected while no measurement had yet agreed with that prior: if a kidnap is declared
        # before any measurement was accepted, it is the prior that was wrong (see _refute_prior).
        self._prior_slots: list[int] = []
        self._rejected_before_agreement: list[gtsam.NonlinearFactor] = []
        self._keep_next_in_final_graph = True
        # A provisional declaration's abandoned track (replayed on a retraction); None outside a probation.
        self._abandoned: AbandonedTrack | None = None

    # ------------------------------------------------------------------ public

    @property
    def initialized(self) -> bool:
        return self._last_pose is not None

    def add_frame(
        self,
        utime: int,
        delta: FloatArray | None,
        delta_covariance: FloatArray | None,
        measurement: FloatArray | None,
        measurement_covariance: FloatArray | None,
        modes: FrameModes | None = None,
    ) -> int:
        """Add frame k (the next index) and update the online estimate.

        Args:
            utime: the frame's time, µs.
            delta: (3,) relative pose from the previous frame (prev_T_curr); None only for frame 0.
            delta_covariance: (3, 3) its covariance on the end pose's (current frame's) axes.
            measurement: (3,) measured world_T_body, θ NaN for a position-only one; None when missing.
            measurement_covariance: (3, 3) in world axes (only the 2×2 block read for position-only).
            modes: the measurement's weighted modes (world axes; position-only exactly when the
                measurement is), or None: the measurement is its only mode. With modes the measurement
                becomes a max-mixture factor (docs/backend.md, "Multimodal measurements").

        Returns:
            k, the frame's index; its results are in :meth:`result` (and :meth:`latest`).

        Raises:
            DataError: a non-finite input or a covariance that is not PSD, naming the frame and utime.
            SolverError: GTSAM failed even after a re-anchoring retry.
        """
        k = self.counts.frames
        self._check_inputs(k, utime, delta, delta_covariance, measurement, measurement_covariance)
        if delta is not None:
            delta = np.asarray(delta, dtype=np.float64)
            assert delta_covariance is not None
            delta_covariance = checked_covariance(
                delta_covariance, "odometry", min_variance=self.config.min_variance, frame=k, utime=utime
            )
        if measurement is not None:
            measurement = np.asarray(measurement, dtype=np.float64)
            assert measurement_covariance is not None
            measurement_covariance = self._checked_measurement_covariance(
                k, utime, measurement, measurement_covariance
            )
            if modes is not None:
                modes = checked_modes(
                    modes, measurement, min_variance=self.config.min_variance, frame=k, utime=utime
                )
        elif modes is not None:
            raise DataError(f"frame {k} (utime {utime}): modes without a measurement")
        # Only now, with every input checked, does the frame exist.
        self.counts.frames += 1
        if measurement is not None:
            self.counts.measurements += 1
            self.counts.multimodal_measurements += modes is not None
        self._frames.utime.append(int(utime))
        self._frames.pose.append(_NAN3)
        self._frames.covariance.append(_NAN33)
        self._frames.status.append("missing" if measurement is None else "used")
        self._frames.nis.append(math.nan)
        self._frames.dimension.append(0)
        self._frames.mode.append(-1)
        if not self.initialized:
            self._pending.append(
                PendingFrame(k, delta, delta_covariance, measurement, measurement_covariance)
            )
            if modes is not None:
                self._pending_modes[k] = modes
            if self.prior is not None:
                self._initialize_from_prior()
            else:
                self._try_global_initialization()
        else:
            assert delta is not None and delta_covariance is not None
            self._step(k, int(utime), delta, delta_covariance, measurement, measurement_covariance, modes)
        return k

    def latest(self) -> tuple[FloatArray, FloatArray, str, int]:
        """The newest frame's online pose (3,), world-axes covariance (3, 3), status and mode used."""
        f = self._frames
        return f.pose[-1], f.covariance[-1], f.status[-1], f.mode[-1]

    def smooth(self) -> FloatArray:
        """Whole-session smoothing: LM on every factor kept; (N, 3) poses (NaN if never initialized)."""
        if not self.initialized or self.config.final_smoothing == "none":
            return np.full((self.counts.frames, 3), np.nan)
        return self._session.smooth(self._frames.pose, self.config)

    def graph(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The whole-session graph and the initial values of the final smoothing (copies)."""
        return self._session.copy()

    def _kidnap_abstentions(self) -> int:
        """The detector's count of multimodal measurements too unsure to be kidnap evidence (0: none)."""
        return 0 if self._detector is None else self._detector.abstentions

    def result(self, smoothed: FloatArray | None = None) -> BackendResult:
        """All per-frame results so far; ``smoothed`` from :meth:`smooth` (NaN when not given)."""
        n = self.counts.frames
        f = self._frames
        return BackendResult(
            utime=np.asarray(f.utime, dtype=np.int64),
            online_pose=np.asarray(f.pose, dtype=np.float64).reshape(n, 3),
            online_covariance=np.asarray(f.covariance, dtype=np.float64).reshape(n, 3, 3),
            status=tuple(f.status),
            nis=np.asarray(f.nis, dtype=np.float64),
            nis_dimension=np.asarray(f.dimension, dtype=np.int64),
            smoothed_pose=np.full((n, 3), np.nan) if smoothed is None else smoothed,
            counts={**self.counts.as_dict(), "kidnap_abstentions": self._kidnap_abstentions()},
            mode=np.asarray(f.mode, dtype=np.int64),
        )

    # ------------------------------------------------------------------ checks

    def _check_inputs(
        self,
        k: int,
        utime: int,
        delta: FloatArray | None,
        delta_covariance: FloatArray | None,
        measurement: FloatArray | None,
        measurement_covariance: FloatArray | None,
    ) -> None:
        if self._frames.utime and int(utime) <= self._frames.utime[-1]:
            raise DataError(
                f"frame {k}: utime {utime} is not after the previous frame's {self._frames.utime[-1]}"
            )
        if k > 0 and (delta is None or delta_covariance is None):
            raise DataError(f"frame {k} (utime {utime}): a relative pose and its covariance are required")
        if delta is not None:
            checked_pose(delta, "relative pose", frame=k, utime=utime)
        if measurement is not None:
            if measurement_covariance is None:
                raise DataError(f"frame {k} (utime {utime}): a measurement needs a covariance")
            checked_pose(measurement[:2], "measured position", frame=k, utime=utime)

    def _checked_measurement_covariance(
        self, k: int, utime: int, measurement: FloatArray, covariance: FloatArray
    ) -> FloatArray:
        c = np.asarray(covariance, dtype=np.float64)
        if np.isfinite(measurement[2]):
            return checked_covariance(
                c, "measurement", min_variance=self.config.min_variance, frame=k, utime=utime
            )
        out = np.full((3, 3), np.nan)
        out[:2, :2] = checked_covariance(
            c[:2, :2], "measurement (position)", min_variance=self.config.min_variance, frame=k, utime=utime
        )
        return out

    # ------------------------------------------------------------------ online steps

    def _step(
        self,
        k: int,
        utime: int,
        delta: FloatArray,
        delta_cov: FloatArray,
        m: FloatArray | None,
        m_cov: FloatArray | None,
        modes: FrameModes | None = None,
    ) -> None:
        assert self._last_pose is not None and self._last_covariance_body is not None
        if self._abandoned is not None:
            self._abandoned.frames.append((k, utime, delta, delta_cov, m, m_cov, modes))
        prev = self._last_pose
        pred, pred_cov = scalar.predict(prev, self._last_covariance_body, delta, delta_cov)
        graph, gated, use = self._model.frame_factors(k, pred, pred_cov, delta, delta_cov, m, m_cov, modes)
        if gated is not None:
            self._frames.nis[k], self._frames.dimension[k] = gated
            held = self._detector is not None and self._prior_slots and self._no_measurement_accepted()
            if not use and held:
                assert m is not None and m_cov is not None
                self._rejected_before_agreement.append(self._model.factor(k, m, m_cov))
        if self._detector is not None:
            nis_k, dim_k = self._frames.nis[k], self._frames.dimension[k]
            pred_world = scalar.covariance_body_to_world(pred_cov, pred[2]) if m is not None else None
            declared = self._detector.observe(
                k, delta, delta_cov, m, m_cov, nis_k, dim_k, pred, pred_world, modes=modes
            )
            if declared is not None and declared.revert and self._abandoned is not None and self._retract(k):
                return
            if declared is not None:
                self._abandoned = None
                refuted = False
                if self._prior_slots and self._no_measurement_accepted() and m is not None:
                    assert m_cov is not None
                    self._refute_prior(k, delta, delta_cov, m, m_cov, modes)
                    refuted = True
                if self._detector.on_probation and not refuted:
                    self._abandoned = AbandonedTrack(
                        k - 1, prev, self._last_covariance_body, self._session.size()
                    )
                    self._abandoned.frames.append((k, utime, delta, delta_cov, m, m_cov, modes))
                self._relocalize(k, utime, declared)
                return
            if not self._detector.on_probation:
                self._abandoned = None
        values = gtsam.Values()
        values.insert(X(k), pose2(pred))
        self._update(k, utime, graph, values, [k])
        self._store(k)
        self._classify(k, m, m_cov, use, modes)

    def _retract(self, k: int) -> bool:
        """The track abandoned by the provisional declaration at frame k0 is confirmed again (within the
        probation): the declaration is retracted. The abandoned track is restored exactly as if it had
        never been abandoned: a fresh online smoother anchored at its last estimate before k0 (pose and
        marginal) is fed every frame since — odometry link included — with each measurement gated
        against that track's own prediction. The online estimates already reported stay as they were
        (they were causal); from frame k on the estimate is the restored track's. In the whole-session
        graph the declaration's prior and everything added since are replaced by the restored factors.
        The declaration frame's status becomes ``rejected`` (its measurement disagreed with the track),
        and the declaration is counted in ``kidnaps_retracted`` instead of ``kidnaps_declared``.

        Returns False, with the online state unchanged, when GTSAM cannot solve the restored track (an
        ill-posed system on a poorly conditioned chain): the caller then reverts to the abandoned track by
        a new declaration, as it does after the probation, and the run goes on."""
        assert self._abandoned is not None
        track, self._abandoned = self._abandoned, None
        k0 = track.frames[0][0]
        logger.info("frame %d: the track abandoned at frame %d is confirmed; declaration retracted", k, k0)
        try:
            restored = track.restore(self.config, self._model, self._frames, self._session, k)
        except RuntimeError as e:
            first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            logger.warning(
                "frame %d: restoring the track abandoned at frame %d failed in GTSAM (%s); reverting to it "
                "by a new declaration instead",
                k,
                k0,
                first_line,
            )
            return False
        self._session.remove(range(track.graph_size, self._session.size()))
        self._session.push_back(restored.factors)
        self._online = restored.online
        self._store(k)
        m_k, m_cov_k, modes_k = track.frames[-1][4], track.frames[-1][5], track.frames[-1][6]
        self._classify(k, m_k, m_cov_k, restored.used_newest, modes_k)
        self.counts.kidnaps_declared -= 1
        self.counts.kidnaps_retracted += 1
        self.counts.rejected += 1
        self._frames.status[k0] = "rejected"
        return True

    def _no_measurement_accepted(self) -> bool:
        return self.counts.used == 0 and self.counts.down_weighted == 0

    def _refute_prior(
        self, k: int, delta: FloatArray, delta_cov: FloatArray, m: FloatArray, m_cov: FloatArray, modes: Modes
    ) -> None:
        """A kidnap declared before any measurement was accepted refutes the initial prior, not the
        odometry: the robot was never moved, the prior was wrong. The online smoother restarts from the
        detector's fit as for a kidnap (the fit is what the next updates need), but the whole-session
        graph drops the prior's factors, keeps the odometry link into X(k) and takes back the
        measurements the gate rejected against the wrong prior, so that the smoothed trajectory of the
        frames before the declaration follows the measurements instead of the refuted prior."""
        logger.info("frame %d: the initial prior is refuted by the first consistent measurements", k)
        self._session.remove(self._prior_slots)
        self._prior_slots = []
        graph = TermGraph()
        graph.add(between_factor(X(k - 1), X(k), delta, delta_cov))
        for factor in self._rejected_before_agreement:
            graph.add(factor)
        self._model.add_measurement(graph, k, m, m_cov, modes=modes)
        self._session.push_back(graph)
        self._rejected_before_agreement = []
        self.counts.priors_refuted += 1
        self._keep_next_in_final_graph = False

    def _relocalize(self, k: int, utime: int, declared: KidnapDeclaration) -> None:
        """A declared kidnap at frame k: no odometry link into X(k) (the odometry across the kidnap is
        not informative), X(k) starts from the detector's fit of the consistent run, fusion resumes."""
        logger.info(
            "frame %d (utime %d): kidnap declared (run of %d measurements, χ² %.1f / %d dof); re-localized",
            k,
            utime,
            len(declared.run_frames),
            declared.chi2,
            declared.dof,
        )
        cov = checked_covariance(declared.covariance, "kidnap fit", min_variance=self.config.min_variance)
        graph = TermGraph()
        graph.add(pose_prior_factor(X(k), declared.pose, cov, None))
        values = gtsam.Values()
        values.insert(X(k), pose2(declared.pose))
        keep = self._keep_next_in_final_graph
        self._keep_next_in_final_graph = True
        self._update(k, utime, graph, values, [k], keep_factors=keep)
        self._store(k)
        self.counts.kidnaps_declared += 1
        self._frames.status[k] = "kidnap"

    def _classify(
        self, k: int, m: FloatArray | None, m_cov: FloatArray | None, used: bool, modes: Modes
    ) -> None:
        """Frame k's status and mode at the updated estimate (with modes: the mode chosen there)."""
        self._frames.mode[k] = -1
        if m is None:
            self.counts.missing += 1
            self._frames.status[k] = "missing"
            return
        assert m_cov is not None
        if not used:
            self.counts.rejected += 1
            self._frames.status[k] = "rejected"
            return
        if modes is not None:
            mode, weight = self._model.mode_at(self._frames.pose[k], modes)
        else:
            mode, weight = 0, self._model.weight_at(self._frames.pose[k], m, m_cov)
        if mode < 0:
            self.counts.rejected += 1
            self._frames.status[k] = "rejected"
            return
        self._frames.mode[k] = mode
        self.counts.secondary_mode_chosen += mode > 0
        if weight < self.config.down_weight_below:
            self.counts.down_weighted += 1
            self._frames.status[k] = "down-weighted"
        else:
            self.counts.used += 1
            self._frames.status[k] = "used"

    def _update(
        self,
        k: int,
        utime: int,
        graph: TermGraph,
        values: gtsam.Values,
        keys: list[int],
        *,
        keep_factors: bool = True,
    ) -> None:
        """Feed new factors and values to the online smoother; keep them for the final smoothing (the
        factors only when ``keep_factors``)."""
        try:
            self._online.update(graph, values, keys)
        except RuntimeError as e:
            self._recover(k, utime, graph, values, keys, e)
        if keep_factors:
            self._session.push_back(graph)
        self._session.values.insert(values)

    def _recover(
        self,
        k: int,
        utime: int,
        graph: TermGraph,
        values: gtsam.Values,
        keys: list[int],
        error: RuntimeError,
    ) -> None:
        """Retry a failed update on a fresh smoother (QR factorization) anchored at the previous estimate
        and marginal."""
        if self._last_pose is None or self._last_covariance_body is None or k == 0:
            raise SolverError(f"GTSAM update failed: {error}", frame=k, utime=utime) from None
        first_line = next((ln for ln in str(error).splitlines() if ln.strip()), "")
        logger.warning(
            "frame %d (utime %d): GTSAM update failed (%s); re-anchoring the online smoother (QR)",
            k,
            utime,
            first_line,
        )
        self.counts.recoveries += 1
        anchor = k - 1
        online = OnlineSmoother(self.config, qr=True)
        seed, seed_values = anchor_seed(
            anchor, self._last_pose, self._last_covariance_body, min_variance=self.config.min_variance
        )
        seeded = TermGraph(seed)
        seeded.push_back(graph)
        seed_values.insert(values)
        try:
            online.update(seeded, seed_values, [anchor, *keys])
        except RuntimeError as e:
            raise SolverError(
                f"GTSAM update failed and re-anchoring did not help: {e}", frame=k, utime=utime
            ) from None
        self._online = online

    def _store(self, k: int) -> None:
        """Read the newest estimate and marginal; keep body axes for the next prediction."""
        pose, cov_body = self._online.estimate(k)
        if not np.isfinite(cov_body).all() or not all(math.isfinite(v) for v in pose.tolist()):
            raise SolverError(
                f"the online estimate is not finite: {pose.tolist()}", frame=k, utime=self._frames.utime[k]
            )
        self._last_pose, self._last_covariance_body = pose, cov_body
        self._frames.pose[k] = pose
        self._frames.covariance[k] = scalar.covariance_body_to_world(cov_body, pose[2])
        self._hold_window(k, cov_body)

    def _hold_window(self, k: int, cov_body: FloatArray) -> None:
        """Hold the fixed-lag window open while the newest heading is unobservable (see
        :meth:`~relocalize.backend.online.OnlineSmoother.hold_window`)."""
        started = self.counts.initialized_at_frame if self.counts.initialized_at_frame is not None else k
        held = self._online.hold_window(k, started, cov_body, self.config)
        if held is not None:
            self.counts.window_held_frames = held

    # ------------------------------------------------------------------ initialization

    def _prior_factors(self, key: int, prior: InitialPrior) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        cov = checked_covariance(prior.covariance, "initial prior", min_variance=self.config.min_variance)
        pose = np.asarray(prior.pose, dtype=np.float64)
        if prior.heading_known:
            graph.add(pose_prior_factor(key, pose, cov, None))
        else:
            graph.add(position_prior_factor(key, pose[:2], cov[:2, :2], None))
            heading_noise = gtsam.noiseModel.Isotropic.Sigma(1, math.sqrt(float(cov[2, 2])))
            graph.add(gtsam.PoseRotationPrior2D(key, pose2(pose), heading_noise))
        return graph

    def _initialize_from_prior(self) -> None:
        assert self.prior is not None and len(self._pending) == 1
        first = self._pending.pop()
        prior = self.prior
        graph = TermGraph(self._prior_factors(X(0), prior))
        self._prior_slots = list(range(self._session.size(), self._session.size() + graph.graph.size()))
        m, m_cov = first.measurement, first.measurement_covariance
        modes = self._pending_modes.pop(0, None)
        used = False
        if m is not None and not prior.consumes_first_measurement:
            assert m_cov is not None
            prior_body = scalar.covariance_world_to_body(prior.covariance, prior.pose[2])
            if modes is not None:
                nis, dim = self._model.mixture_innovation(np.asarray(prior.pose), prior_body, modes)
                used = True  # the max-mixture factor's null component is its gate
            else:
                nis, dim = self._model.innovation(np.asarray(prior.pose), prior_body, m, m_cov)
                used = self._model.passes_gate(nis, dim)
            self._frames.nis[0], self._frames.dimension[0] = nis, dim
            if used:
                self._model.add_measurement(graph, 0, m, m_cov, prior.covariance, modes, at=prior.pose)
        values = gtsam.Values()
        start = np.array(prior.pose, dtype=np.float64)
        if not prior.heading_known and m is not None and np.isfinite(m[2]):
            start[2] = m[2]
        values.insert(X(0), pose2(start))
        self._update(0, self._frames.utime[0], graph, values, [0])
        self._store(0)
        self.counts.initialized_at_frame = 0
        if m is not None and prior.consumes_first_measurement:
            self.counts.used += 1
            self._frames.mode[0] = 0
        else:
            self._classify(0, m, m_cov, used, modes)
        if self._detector is not None:
            self._detector.observe(
                0, None, None, m, m_cov, self._frames.nis[0], self._frames.dimension[0], modes=modes
            )

    def _try_global_initialization(self) -> None:
        """``--prior none``: initialize once the latest measurements agree with odometry.

        The window is the newest ``init_window`` measurements, extended backwards (for position-only
        ones) until the odometry between its ends spans ``init_min_travel_m``: the heading of a
        position-only window is unobservable without motion.
        """
        measured = [i for i, p in enumerate(self._pending) if p.measurement is not None]
        if len(measured) < self.config.init_window:
            return
        odo = odometry_chain([p.delta for p in self._pending])
        fit = fit_alignment(
            self._pending,
            odo,
            measured,
            self.config.init_window,
            min_travel_m=self.config.init_min_travel_m,
            probability=self.config.init_probability,
        )
        if fit is not None:
            self._insert_pending(fit.world_T_odo, odo, fit.window)

    def _insert_pending(self, world_T_odo: FloatArray, odo: FloatArray, window: tuple[int, ...]) -> None:
        """Insert every buffered frame at once: window measurements used, earlier ones rejected."""
        pending, self._pending = self._pending, []
        modes, self._pending_modes = self._pending_modes, {}
        first_key = self.counts.frames - len(pending)
        poses = compose(world_T_odo, odo)
        values = gtsam.Values()
        w0 = window[0]
        mean_pos_cov = np.mean([pending[i].measurement_covariance[:2, :2] for i in window], axis=0)  # type: ignore[index]
        anchor_cov = np.zeros((3, 3))
        # A weak anchor: the window's measurements carry the information; this only keeps the first
        # update determined (e.g. the heading of a short, straight position-only window).
        anchor_cov[:2, :2] = 100.0 * mean_pos_cov
        anchor_cov[2, 2] = (math.pi / 2) ** 2
        graph = TermGraph(self._prior_factors(X(first_key + w0), InitialPrior(poses[w0], anchor_cov)))
        for i, p in enumerate(pending):
            k = first_key + i
            if i > 0:
                assert p.delta is not None and p.delta_covariance is not None
                graph.add(between_factor(X(k - 1), X(k), p.delta, p.delta_covariance))
            values.insert(X(k), pose2(poses[i]))
            if p.measurement is not None and i in window:
                assert p.measurement_covariance is not None
                m_k, m_cov_k = p.measurement, p.measurement_covariance
                self._model.add_measurement(graph, k, m_k, m_cov_k, modes=modes.get(k), at=poses[i])
        last = first_key + len(pending) - 1
        self._update(last, self._frames.utime[last], graph, values, list(range(first_key, last + 1)))
        self._store(last)
        self.counts.initialized_at_frame = last
        for i, p in enumerate(pending):
            k = first_key + i
            if p.measurement is None:
                self.counts.missing += 1
                self._frames.status[k] = "missing"
            elif i in window:
                self.counts.used += 1
                self._frames.status[k] = "used"
                self._frames.mode[k] = self._model.mode_at(poses[i], modes[k])[0] if k in modes else 0
            else:
                self.counts.rejected += 1
                self.counts.rejected_before_initialization += 1
                self._frames.status[k] = "rejected"
