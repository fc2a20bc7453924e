"""Kidnap detection: a pure component fed one frame at a time by the back end.

A robust kernel or a χ² gate alone does the wrong thing after a kidnap: every new measurement disagrees
with odometry, so a gated back end rejects them all and follows odometry forever, and a plain Gaussian one
drags the estimate across slowly and smears the error over the trajectory. The detector separates the
two situations a run of disagreeing measurements can come from:

- **unrelated outliers** (a burst of gross errors): the measurements disagree with the prediction *and*
  with each other;
- **a kidnap** (or a wrong initial prior): the measurements disagree with the prediction but agree with
  each other once the odometry between them is taken into account — they describe one consistent
  trajectory somewhere else.

Test, at every frame with a measurement:

1. *disagreement*: the measurement's NIS against the predicted pose and its marginal covariance exceeds
   the χ² quantile ``disagree_probability`` with the measurement's own dimension (3 full pose, 2
   position-only); a measurement that agrees ends the current run. A measurement with weighted modes
   (:class:`FrameModes`) disagrees only when **no mode** agrees: each mode's NIS against the prediction
   exceeds the χ² quantile ``mode_agree_probability`` (the back end's gate) with the mode's dimension.
   A look-alike run whose frames also carry the true place as a mode never starts a run; the run of a
   multimodal measurement is fitted on its most probable mode. A multimodal measurement whose modes all
   disagree but whose most probable mode weighs less than ``min_evidence_weight`` *abstains*: the image
   fits no one place with confidence, so it neither starts nor extends a run;
2. once the run holds ``window`` disagreeing measurements (extended backwards, for position-only ones,
   until the odometry spans ``min_travel_m``: their heading is unobservable without motion), the odometry
   chain across the run is fitted to them by a weighted SE(2) transform world_T_odo — the fit of
   :mod:`relocalize.backend.alignment`, which the back end's global initialization (``--prior none``) uses
   too — and the run is *consistent* when the fit's χ² stays below the quantile
   ``consistency_probability`` with Σ dims − 3 degrees of freedom;
3. *look-alike check*: a consistent run whose hypothesis also explains measurements (or modes) before the
   run that the track rejected (while it was confirmed in between) is a look-alike place the regressor
   flickers to (a mode history that returns), not a kidnap, and is refused — until the run reaches
   ``ambiguous_window`` measurements, longer than a flicker lasts (the track may itself be the
   look-alike twin, after a kidnap into such a place);
4. a consistent run that passes is a declared kidnap: :meth:`KidnapDetector.observe` returns a
   :class:`KidnapDeclaration` with the newest frame's pose from the fit and its covariance (world axes;
   times the run's length with ``run_counts_once``: the run's errors are correlated). The declaration
   is provisional for ``probation`` measurement frames: ``revert_window`` consistent measurements that
   agree with the abandoned track (propagated by odometry, its covariance with the odometry chain's) return
   to it (a declaration flagged ``revert``, on which the back end retracts the previous one and restores
   that track); one mode of a multimodal measurement is enough. The probation outlasts a look-alike run
   of single-Gaussian measurements (which is causally a teleport until it ends), so that its
   declaration is retracted when the true place comes back.

The back end then cuts the odometry link into the newest frame, starts the new pose from the declaration
and resumes fusion (:mod:`relocalize.backend.smoother`). Defaults and their false-alarm rates: docs/kidnap.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.alignment import (
    PendingFrame,
    chain_covariance,
    fit_alignment,
    pose_covariance,
    transform_jacobian,
)
from relocalize.errors import ConfigError
from relocalize.geometry import between, compose, covariance_body_to_world, inverse, wrap_angle
from relocalize.stats import chi2_quantile
from relocalize.types import MeasurementModes

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class KidnapConfig:
    """Thresholds of the kidnap detector (keys ``backend.kidnap.*``; defaults justified in docs/kidnap.md).

    Attributes:
        window: consecutive disagreeing measurements (frames with a measurement) needed before the run is
            tested for mutual consistency; also the smallest possible detection delay, in frames.
        disagree_probability: χ² probability (the measurement's own dimension, 3 or 2) above whose quantile
            a measurement's NIS against the prediction counts as disagreeing.
        consistency_probability: χ² probability (Σ dims − 3 dof) below whose quantile the run's fit to the
            odometry counts as mutually consistent.
        min_travel_m: a run of position-only measurements must span at least this odometry distance.
        max_run: the longest run kept (frames with a measurement); older ones are dropped.
        history: measurement frames remembered for the look-alike check (and the revert).
        look_alike_check: refuse a run whose hypothesis also explains measurements *before* the run that
            the track rejected while being confirmed in between — the signature of a look-alike place
            (the regressor flickering between two places), not of a kidnap.
        revert_window: after a declaration, this many consistent measurements that agree with the
            abandoned track (propagated by odometry) return to it: the declaration was a look-alike.
            1: the newest measurement alone, when it disagrees with the new track and agrees with the
            abandoned one (no consistency fit).
        ambiguous_window: a run refused by the look-alike check is declared anyway (provisionally, as
            every declaration) once it holds this many consecutive disagreeing measurements: longer than
            a look-alike flicker lasts, so that a track which is itself on the look-alike twin (after a
            kidnap into a look-alike place) does not lock the true place out for as long as its
            measurements stay in the history.
        run_counts_once: the declared pose's covariance is the fit's times the run's length: the run's
            measurements count as one. A learned regressor's errors are correlated over seconds (the
            run is one second), so the fit's covariance, computed as if they were independent, is too
            small by about that factor; a too-confident new pose gates out or down-weights the next,
            less correlated measurements and converges slowly.
        probation: measurement frames after a declaration during which the abandoned track is kept and
            the declaration is provisional: a revert within it *retracts* the declaration (the back end
            restores the abandoned track; the declaration is counted as retracted, not as a kidnap).
            The default (250 frames, 50 s at 5 Hz, with ``history`` 250 and
            ``carry_abandoned_covariance``) outlasts a look-alike run (15–40 s), so that a run declared
            provisionally is retracted when the true place comes back instead of its return being
            declared as a second kidnap (docs/kidnap.md; chosen on the kidnap protocol with look-alike
            runs and the defaults study's 16 logs, docs/results.md).
        carry_abandoned_covariance: propagate the abandoned track's covariance along the odometry chain
            since the declaration (a long probation needs it); False keeps a fixed slack.
        mode_agree_probability: χ² probability (the mode's dimension) below whose quantile one mode of a
            multimodal measurement agrees with a pose: the back end's gate (``robust``'s
            ``gate_probability``), so that a mode the max-mixture factor may use explains the frame.
        min_evidence_weight: a multimodal measurement none of whose modes agrees with the track is
            evidence of a kidnap only when its most probable mode has at least this weight; below it
            the image fits no one place with confidence (the rest of its probability is spread over
            other places or left to the null component) and the frame abstains: it neither starts
            nor extends a run (a mode that agrees with the track still ends one). 0 turns it off;
            single-Gaussian measurements are unaffected. The default (0.5) is the smallest weight
            with no declaration on the trained ``mixture`` head's calibration sessions; larger ones
            only slow teleport recovery (docs/kidnap.md, docs/results.md).
    """

    window: int = 5
    disagree_probability: float = 0.999
    consistency_probability: float = 0.99
    min_travel_m: float = 5.0
    max_run: int = 50
    history: int = 250
    look_alike_check: bool = True
    revert_window: int = 1
    probation: int = 250
    ambiguous_window: int = 25
    run_counts_once: bool = True
    mode_agree_probability: float = 0.9999
    carry_abandoned_covariance: bool = True
    min_evidence_weight: float = 0.5


def check_kidnap_config(c: KidnapConfig) -> None:
    """Raise :class:`ConfigError` for a value out of range."""
    if c.window < 2:
        raise ConfigError(f"backend.kidnap.window must be >= 2, got {c.window}")
    if c.max_run < c.window:
        raise ConfigError(f"backend.kidnap.max_run must be >= window ({c.window}), got {c.max_run}")
    if c.history < c.max_run:
        raise ConfigError(f"backend.kidnap.history must be >= max_run ({c.max_run}), got {c.history}")
    if not 1 <= c.revert_window <= c.window:
        raise ConfigError(f"backend.kidnap.revert_window must be in [1, window], got {c.revert_window}")
    if not c.window <= c.ambiguous_window <= c.max_run:
        raise ConfigError(
            f"backend.kidnap.ambiguous_window must be in [window, max_run], got {c.ambiguous_window}"
        )
    if not 1 <= c.probation <= c.history:
        raise ConfigError(f"backend.kidnap.probation must be in [1, history], got {c.probation}")
    for name in ("disagree_probability", "consistency_probability", "mode_agree_probability"):
        p = getattr(c, name)
        if not 0.0 < p < 1.0:
            raise ConfigError(f"backend.kidnap.{name} must be in (0, 1), got {p}")
    if not c.min_travel_m >= 0.0:
        raise ConfigError(f"backend.kidnap.min_travel_m must be >= 0, got {c.min_travel_m}")
    if not 0.0 <= c.min_evidence_weight <= 1.0:
        raise ConfigError(
            f"backend.kidnap.min_evidence_weight must be in [0, 1], got {c.min_evidence_weight}"
        )


@dataclass(frozen=True)
class KidnapDeclaration:
    """A declared kidnap.

    Attributes:
        frame: the frame at which it is declared (the newest of the run).
        run_frames: the frames whose measurements form the consistent run, oldest first.
        pose: (3,) world_T_body of ``frame`` from the fit.
        covariance: (3, 3) its covariance, **world axes** (the fit's uncertainty, Gauss–Newton).
        chi2: the fit's χ²; ``dof`` its degrees of freedom.
        revert: True when it returns to the track abandoned by the previous declaration, within that
            declaration's probation: the back end retracts the previous declaration.
    """

    frame: int
    run_frames: tuple[int, ...]
    pose: FloatArray
    covariance: FloatArray
    chi2: float
    dof: int
    revert: bool = False


@dataclass(frozen=True)
class FrameModes:
    """The weighted Gaussian modes of one frame's measurement, most probable first.

    Attributes:
        pose: (K, 3) each mode's world_T_body (θ NaN: position-only).
        covariance: (K, 3, 3) world axes.
        weight: (K,) in (0, 1], summing to at most 1 (the rest is the null component).
    """

    pose: FloatArray
    covariance: FloatArray
    weight: FloatArray

    @staticmethod
    def of(modes: MeasurementModes | None, row: int) -> FrameModes | None:
        """Measurement ``row``'s modes from a modes table (None when it carries none)."""
        if modes is None:
            return None
        sl = modes.of(row)
        if sl.start == sl.stop:
            return None
        return FrameModes(modes.pose[sl], modes.covariance[sl], modes.weight[sl])


@dataclass
class _Frame(PendingFrame):
    """One remembered frame: its inputs, whether its measurement disagreed with the track, and its pose
    ``odo`` (3,) in the odometry chain of the remembered frames (any fixed origin). ``measurement`` is
    what a run's fit uses (a multimodal measurement's most probable mode); ``hypotheses`` every (pose,
    covariance) the measurement offers (the measurement alone, or each mode), ``mode_disagreed`` which of
    them the track rejected, ``multimodal`` whether they are modes (judged at the gate's quantile)."""

    disagreed: bool
    odo: FloatArray
    hypotheses: list[tuple[FloatArray, FloatArray]]
    mode_disagreed: list[bool]
    multimodal: bool


@dataclass(frozen=True)
class _Hypothesis:
    """Where a run (or the abandoned track) puts the robot: ``transform`` is world_T_odo (from a
    consistent run's :class:`~relocalize.backend.alignment.Alignment`, or the abandoned track's
    propagation), ``pose`` the newest frame's (world) and ``covariance`` its covariance (world axes),
    ``odo`` the remembered frames' poses in the odometry chain."""

    window: list[int]
    transform: FloatArray
    pose: FloatArray
    covariance: FloatArray
    chi2: float
    dof: int
    odo: FloatArray


class KidnapDetector:
    """Watches the innovation sequence; returns a declaration when a consistent disagreeing run appears.

    Args:
        config: thresholds (:class:`KidnapConfig`).
    """

    def __init__(self, config: KidnapConfig) -> None:
        check_kidnap_config(config)
        self.config = config
        self._disagree = {d: chi2_quantile(config.disagree_probability, d) for d in (2, 3)}
        self._mode_agree = {d: chi2_quantile(config.mode_agree_probability, d) for d in (2, 3)}
        self._consistent = chi2_quantile(config.consistency_probability, 3)
        self._hist: list[_Frame] = []
        self._hist_measured = 0  # frames of _hist with a measurement
        # The track abandoned by the last provisional declaration: (frame, predicted pose, its world-axes
        # covariance, measurement count at the declaration); None outside a probation.
        self._shadow: tuple[int, FloatArray, FloatArray, int] | None = None
        self._measured = 0
        #: Runs refused by the look-alike check (counted once per run).
        self.look_alike_refusals = 0
        #: Multimodal measurements that disagreed but abstained (most probable mode below
        #: ``min_evidence_weight``).
        self.abstentions = 0
        self._refused_run_start: int | None = None
        self._floor = -1

    def reset(self) -> None:
        """Forget everything (after a re-initialization of the track)."""
        self._hist, self._shadow, self._refused_run_start, self._floor = [], None, None, -1
        self._hist_measured = 0

    @property
    def on_probation(self) -> bool:
        """A provisional declaration can still be retracted (its abandoned track is kept)."""
        return self._shadow is not None

    def observe(
        self,
        k: int,
        delta: FloatArray | None,
        delta_covariance: FloatArray | None,
        measurement: FloatArray | None,
        measurement_covariance: FloatArray | None,
        nis: float,
        dimension: int,
        predicted: FloatArray | None = None,
        predicted_covariance_world: FloatArray | None = None,
        modes: FrameModes | None = None,
    ) -> KidnapDeclaration | None:
        """Add frame k; a declaration when the run it ends is a kidnap, else None.

        Args:
            k: the frame index.
            delta: (3,) relative pose from the previous frame (prev_T_curr); None for the first frame.
            delta_covariance: (3, 3) its covariance on the end pose's axes.
            measurement: (3,) measured world_T_body (θ NaN: position-only), or None.
            measurement_covariance: (3, 3) world axes.
            nis: the measurement's squared Mahalanobis innovation against the prediction (NaN: none).
            dimension: its dimension, 3 or 2 (0 without a measurement).
            predicted: (3,) the track's predicted pose at k (kept as the abandoned track on a declaration).
            predicted_covariance_world: (3, 3) its covariance, world axes.
            modes: the measurement's weighted modes (None: the measurement is its only mode). Judged
                against ``predicted`` mode by mode; without a prediction (the first frame) by ``nis``.
        """
        disagreed = (
            measurement is not None and math.isfinite(nis) and nis > self._disagree.get(dimension, math.inf)
        )
        multimodal = measurement is not None and modes is not None and len(modes.weight) > 0
        hypotheses: list[tuple[FloatArray, FloatArray]] = []
        if multimodal:
            assert modes is not None
            hypotheses = [(modes.pose[i], modes.covariance[i]) for i in range(len(modes.weight))]
            measurement, measurement_covariance = hypotheses[0]
        elif measurement is not None:
            assert measurement_covariance is not None
            hypotheses = [(measurement, measurement_covariance)]
        mode_disagreed = [disagreed] * len(hypotheses)
        if multimodal and predicted is not None and predicted_covariance_world is not None:
            mode_disagreed = [
                not self._within(m, r, predicted, predicted_covariance_world, self._mode_agree)
                for m, r in hypotheses
            ]
            disagreed = all(mode_disagreed)
        abstain = (
            disagreed
            and multimodal
            and modes is not None
            and float(modes.weight[0]) < self.config.min_evidence_weight
        )
        if abstain:
            # no evidence either way: remembered for the odometry chain only, as a frame without one
            self.abstentions += 1
            self._measured += 1
            measurement = measurement_covariance = None
            hypotheses, mode_disagreed, disagreed, multimodal = [], [], False, False
        if not self._hist:
            delta, delta_covariance = None, None  # the chain starts here
        odo = np.zeros(3) if not self._hist or delta is None else scalar.compose(self._hist[-1].odo, delta)
        self._hist.append(
            _Frame(
                k,
                delta,
                delta_covariance,
                measurement,
                measurement_covariance,
                disagreed,
                odo,
                hypotheses,
                mode_disagreed,
                multimodal,
            )
        )
        if measurement is not None:
            self._measured += 1
            self._hist_measured += 1
        self._trim()
        if self._shadow is not None and self._measured - self._shadow[3] > self.config.probation:
            self._shadow = None  # probation over: the declaration stands
        if not disagreed:
            return None
        found = self._test(k)
        if found is not None and found.revert:
            self._shadow = None
        elif found is not None:
            self._shadow = None
            if predicted is not None and predicted_covariance_world is not None:
                pose = np.array(predicted, dtype=np.float64)  # a copy: the caller may reuse its array
                self._shadow = (k, pose, np.array(predicted_covariance_world), self._measured)
        return found

    def _trim(self) -> None:
        excess = self._hist_measured - self.config.history
        if excess > 0:
            # Start at the measured frame after the ``excess`` oldest ones (once full, one per frame).
            start = dropped = 0
            while dropped < excess:
                dropped += self._hist[start].measurement is not None
                start += 1
            while self._hist[start].measurement is None:
                start += 1
            self._hist = self._hist[start:]
            self._hist[0].delta = self._hist[0].delta_covariance = None
            self._hist_measured = self.config.history
        if self._shadow is not None and not any(f.frame == self._shadow[0] for f in self._hist):
            self._shadow = None

    def _run_start(self) -> int:
        """Index of the current run's first frame: after the last agreeing measurement and the last
        declaration."""
        start = 0
        for i in range(len(self._hist) - 1, -1, -1):
            f = self._hist[i]
            if f.frame <= self._floor or (f.measurement is not None and not f.disagreed):
                start = i + 1
                break
        return start

    def _test(self, k: int) -> KidnapDeclaration | None:
        c = self.config
        run0 = self._run_start()
        run = [i for i in range(run0, len(self._hist)) if self._hist[i].measurement is not None]
        run = run[-c.max_run :]
        if self._shadow is not None and c.revert_window == 1:
            back = self._shadow_agrees()
            if back is not None:
                self._reflag_since(self._shadow[0], back)
                return self._declare(k, back, revert=True)
        elif self._shadow is not None and len(run) >= c.revert_window:
            fit = self._fit(run[-c.revert_window :], c.revert_window)
            if fit is not None and self._matches_shadow(fit):
                self._reflag_since(self._shadow[0], fit)
                return self._declare(k, fit, revert=True)
        if len(run) < c.window:
            return None
        fit = self._fit(run, c.window)
        if fit is None:
            return None
        if c.look_alike_check and len(run) < c.ambiguous_window and self._explains_earlier(fit, run0):
            if self._refused_run_start != self._hist[run0].frame:
                self._refused_run_start = self._hist[run0].frame
                self.look_alike_refusals += 1
            return None
        return self._declare(k, fit, revert=False)

    def _reflag_since(self, k0: int, fit: _Hypothesis) -> None:
        """After a revert to the track abandoned at frame k0: the measurements since then are flagged
        as that track would have flagged them (disagreeing when the fit's hypothesis rejects them)."""
        poses = compose(fit.transform, fit.odo)
        for i, f in enumerate(self._hist):
            if f.frame >= k0 and f.measurement is not None:
                f.mode_disagreed = [not a for a in self._agreement(f, poses[i], fit.covariance)]
                f.disagreed = all(f.mode_disagreed)

    def _agreement(self, f: _Frame, pose: FloatArray, pose_covariance: FloatArray) -> list[bool]:
        """Which of the frame's hypotheses (the measurement, or each mode) agree with a pose."""
        quantile = self._mode_agree if f.multimodal else self._disagree
        return [self._within(m, r, pose, pose_covariance, quantile) for m, r in f.hypotheses]

    def _agrees(self, f: _Frame, pose: FloatArray, pose_covariance: FloatArray) -> bool:
        return any(self._agreement(f, pose, pose_covariance))

    @staticmethod
    def _within(
        m: FloatArray,
        r: FloatArray,
        pose: FloatArray,
        pose_covariance: FloatArray,
        quantile: dict[int, float],
    ) -> bool:
        """NIS of measurement m (covariance r) against a pose (its covariance), within the quantile of
        the measurement's dimension."""
        if math.isfinite(float(m[2])):
            nu = np.array([m[0] - pose[0], m[1] - pose[1], scalar.wrap(float(m[2] - pose[2]))])
            s, dim = r + pose_covariance, 3
        else:
            nu, s, dim = m[:2] - pose[:2], r[:2, :2] + pose_covariance[:2, :2], 2
        return scalar.mahalanobis2(nu, s) <= quantile[dim]

    def _declare(self, k: int, fit: _Hypothesis, *, revert: bool) -> KidnapDeclaration:
        # Its frames keep their flag (the track rejected them), so that a look-alike that comes back is
        # recognised; the next run starts after this frame.
        self._floor = k
        covariance = fit.covariance * (len(fit.window) if self.config.run_counts_once else 1.0)
        return KidnapDeclaration(
            frame=k,
            run_frames=tuple(self._hist[i].frame for i in fit.window),
            pose=fit.pose,
            covariance=covariance,
            chi2=fit.chi2,
            dof=fit.dof,
            revert=revert,
        )

    def _fit(self, pool: list[int], size: int) -> _Hypothesis | None:
        """The run's hypothesis from a consistent fit of the newest ``size`` measurements of ``pool``
        (indices into the history), else None."""
        odo = np.array([f.odo for f in self._hist])
        fit = fit_alignment(
            self._hist,
            odo,
            pool,
            size,
            min_travel_m=self.config.min_travel_m,
            probability=self.config.consistency_probability,
        )
        if fit is None or fit.covariance is None:
            return None
        newest = odo[-1]
        pose = np.asarray(compose(fit.world_T_odo, newest), dtype=np.float64)
        cov = pose_covariance(fit.world_T_odo, newest, fit.covariance)
        return _Hypothesis(list(fit.window), fit.world_T_odo, pose, cov, fit.chi2, fit.dof, odo)

    def _shadow_agrees(self) -> _Hypothesis | None:
        """The newest measurement agrees with the abandoned track propagated by odometry: that track
        as a fit (its pose, covariance and transform world_T_odo), else None."""
        assert self._shadow is not None
        k0, pose0, cov0, _ = self._shadow
        odo = np.array([f.odo for f in self._hist])
        i0 = next(i for i, f in enumerate(self._hist) if f.frame == k0)
        step = between(odo[i0], odo[-1])
        now = np.asarray(compose(pose0, step), dtype=np.float64)
        cov = cov0 + np.diag([1.0, 1.0, 1e-2])
        if self.config.carry_abandoned_covariance:
            # The abandoned track's covariance carried along the odometry since (lever arm of its
            # heading, the chain's own), plus the slack.
            jac = transform_jacobian(pose0, step)
            chain = covariance_body_to_world(chain_covariance(self._hist, i0)[-1], now[2])
            cov = jac @ cov0 @ jac.T + chain + np.diag([1.0, 1.0, 1e-2])
        if not self._agrees(self._hist[-1], now, cov):
            return None
        transform = np.asarray(compose(now, inverse(odo[-1])), dtype=np.float64)
        return _Hypothesis([len(self._hist) - 1], transform, now, cov, 0.0, 0, odo)

    def _matches_shadow(self, fit: _Hypothesis) -> bool:
        """The fit's newest pose agrees with the abandoned track propagated by odometry."""
        assert self._shadow is not None
        k0, pose0, cov0, _ = self._shadow
        i0 = next(i for i, f in enumerate(self._hist) if f.frame == k0)
        now = compose(pose0, between(fit.odo[i0], fit.odo[-1]))
        d = fit.pose - now
        d[2] = float(wrap_angle(d[2]))
        s = fit.covariance + cov0 + np.diag([1.0, 1.0, 1e-2])
        return bool(d @ np.linalg.solve(s, d) <= self._consistent)

    def _explains_earlier(self, fit: _Hypothesis, run0: int) -> bool:
        """Some measurement (or mode) before the run, rejected by the track, agrees with the fit's
        hypothesis."""
        poses = compose(fit.transform, fit.odo[:run0])
        for i, f in enumerate(self._hist[:run0]):
            if f.measurement is None or not any(f.mode_disagreed):
                continue
            agreement = self._agreement(f, poses[i], fit.covariance)
            if any(a and d for a, d in zip(agreement, f.mode_disagreed, strict=True)):
                return True
        return False
