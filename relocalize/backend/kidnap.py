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
   position-only); a measurement that agrees ends the current run;
2. once the run holds ``window`` disagreeing measurements (extended backwards, for position-only ones,
   until the odometry spans ``min_travel_m``: their heading is unobservable without motion), the odometry
   chain across the run is fitted to them by a weighted SE(2) transform world_T_odo — the same fit the
   back end's global initialization (``--prior none``) uses — and the run is *consistent* when the fit's
   χ² stays below the quantile ``consistency_probability`` with Σ dims − 3 degrees of freedom;
3. a consistent run is a declared kidnap: :meth:`KidnapDetector.observe` returns a
   :class:`KidnapDeclaration` with the newest frame's pose from the fit and its covariance (world axes).

The back end then cuts the odometry link into the newest frame, starts the new pose from the declaration
and resumes fusion (:mod:`relocalize.backend.smoother`). Defaults and their false-alarm rates: docs/kidnap.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from relocalize.errors import ConfigError
from relocalize.geometry import compose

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
    """

    window: int = 5
    disagree_probability: float = 0.999
    consistency_probability: float = 0.99
    min_travel_m: float = 5.0
    max_run: int = 50


def check_kidnap_config(c: KidnapConfig) -> None:
    """Raise :class:`ConfigError` for a value out of range."""
    if c.window < 2:
        raise ConfigError(f"backend.kidnap.window must be >= 2, got {c.window}")
    if c.max_run < c.window:
        raise ConfigError(f"backend.kidnap.max_run must be >= window ({c.window}), got {c.max_run}")
    for name in ("disagree_probability", "consistency_probability"):
        p = getattr(c, name)
        if not 0.0 < p < 1.0:
            raise ConfigError(f"backend.kidnap.{name} must be in (0, 1), got {p}")
    if not c.min_travel_m >= 0.0:
        raise ConfigError(f"backend.kidnap.min_travel_m must be >= 0, got {c.min_travel_m}")


@dataclass(frozen=True)
class KidnapDeclaration:
    """A declared kidnap.

    Attributes:
        frame: the frame at which it is declared (the newest of the run).
        run_frames: the frames whose measurements form the consistent run, oldest first.
        pose: (3,) world_T_body of ``frame`` from the fit.
        covariance: (3, 3) its covariance, **world axes** (the fit's uncertainty, Gauss–Newton).
        chi2: the fit's χ²; ``dof`` its degrees of freedom.
    """

    frame: int
    run_frames: tuple[int, ...]
    pose: FloatArray
    covariance: FloatArray
    chi2: float
    dof: int


@dataclass
class _Frame:
    """One frame of the current run (same field names as the back end's pending frames)."""

    utime: int
    delta: FloatArray | None
    delta_covariance: FloatArray | None
    measurement: FloatArray | None
    measurement_covariance: FloatArray | None


class KidnapDetector:
    """Watches the innovation sequence; returns a declaration when a consistent disagreeing run appears.

    Args:
        config: thresholds (:class:`KidnapConfig`).
    """

    def __init__(self, config: KidnapConfig) -> None:
        check_kidnap_config(config)
        self.config = config
        self._disagree = {d: float(chi2.ppf(config.disagree_probability, d)) for d in (2, 3)}
        self._run: list[_Frame] = []
        self._frames: list[int] = []

    def reset(self) -> None:
        """Forget the current run (after a declaration or a re-initialization)."""
        self._run, self._frames = [], []

    def observe(
        self,
        k: int,
        delta: FloatArray | None,
        delta_covariance: FloatArray | None,
        measurement: FloatArray | None,
        measurement_covariance: FloatArray | None,
        nis: float,
        dimension: int,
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
        """
        if measurement is not None and not (
            math.isfinite(nis) and nis > self._disagree.get(dimension, math.inf)
        ):
            self.reset()
            return None
        if not self._run and measurement is None:
            return None
        self._run.append(_Frame(k, delta, delta_covariance, measurement, measurement_covariance))
        self._frames.append(k)
        self._trim()
        if measurement is None:
            return None
        return self._test()

    def _trim(self) -> None:
        measured = [i for i, f in enumerate(self._run) if f.measurement is not None]
        if len(measured) > self.config.max_run:
            start = measured[len(measured) - self.config.max_run]
            self._run, self._frames = self._run[start:], self._frames[start:]

    def _test(self) -> KidnapDeclaration | None:
        from relocalize.backend import smoother  # the global initialization's fit; it imports this module

        measured = [i for i, f in enumerate(self._run) if f.measurement is not None]
        c = self.config
        if len(measured) < c.window:
            return None
        start = len(measured) - c.window
        window = measured[start:]
        odo = smoother._chain([f.delta for f in self._run])
        full = any(math.isfinite(float(self._run[i].measurement[2])) for i in window)  # type: ignore[index]
        if not full:
            while start > 0 and smoother._travel(odo, measured[start:]) < c.min_travel_m:
                start -= 1
            window = measured[start:]
            if smoother._travel(odo, window) < c.min_travel_m:
                return None
        w0 = window[0]
        pending = [
            smoother._Pending(f.utime, f.delta, f.delta_covariance, f.measurement, f.measurement_covariance)
            for f in self._run
        ]
        odo_cov = smoother._chain_covariance(pending, w0)
        meas = np.array([self._run[i].measurement for i in window])
        meas_cov = np.array([self._run[i].measurement_covariance for i in window])
        guess = smoother._align(odo[window], meas, meas_cov)
        world_T_odo = smoother._refine_alignment(guess, odo[window], odo_cov[window], meas, meas_cov)
        value, dof = smoother._alignment_chi2(world_T_odo, odo[window], odo_cov[window], meas, meas_cov)
        if dof <= 0 or value > float(chi2.ppf(c.consistency_probability, dof)):
            return None
        info = np.zeros((3, 3))
        for _, s, jac in smoother._residuals(world_T_odo, odo[window], odo_cov[window], meas, meas_cov):
            info += jac.T @ np.linalg.solve(s, jac)
        try:
            fit_cov = np.asarray(np.linalg.inv(info), dtype=np.float64)
        except np.linalg.LinAlgError:
            return None
        newest = odo[-1]
        pose = compose(world_T_odo, newest)
        cov = newest_pose_covariance(world_T_odo, newest, fit_cov)
        declaration = KidnapDeclaration(
            frame=self._frames[-1],
            run_frames=tuple(self._frames[i] for i in window),
            pose=np.asarray(pose, dtype=np.float64),
            covariance=cov,
            chi2=float(value),
            dof=int(dof),
        )
        self.reset()
        return declaration


def newest_pose_covariance(
    world_T_odo: FloatArray, odo_pose: FloatArray, fit_covariance: FloatArray
) -> FloatArray:
    """World-axes covariance (3, 3) of world_T_odo ∘ odo_pose given the fit's (tx, ty, φ) covariance.

    p = R(φ)·o + t, θ = φ + o_θ, so ∂(p, θ)/∂(tx, ty, φ) = [[1, 0, −s·ox − c·oy], [0, 1, c·ox − s·oy],
    [0, 0, 1]].
    """
    c, s = math.cos(float(world_T_odo[2])), math.sin(float(world_T_odo[2]))
    ox, oy = float(odo_pose[0]), float(odo_pose[1])
    jac = np.array([[1.0, 0.0, -s * ox - c * oy], [0.0, 1.0, c * ox - s * oy], [0.0, 0.0, 1.0]])
    out = jac @ fit_covariance @ jac.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)
