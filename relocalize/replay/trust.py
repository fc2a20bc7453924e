"""Measurement trust in the replay: each frame's covariance rescaled by what the data support.

The truth-free estimator of :mod:`relocalize.evaluation.trust` is fitted causally — frame k's factors come
from a window of the measurements *before* k and the odometry between them, refitted every
``update_every_s`` — and applied to the stated covariance of frame k before the back end sees it (gate,
kernel and factor all use the rescaled covariance). Three modes (``[trust] mode``):

- ``off``: the stated covariances, unchanged (every preset at b7fc612);
- ``scale``: per part, the stated covariance times (σ²_w + σ²_c) / stated — the marginal error variance
  the measurements' disagreement with odometry supports (clipped to [``min_scale``, ``max_scale``]);
- ``inflate``: ``scale`` times the long-run inflation (σ²_w + σ²_c (1 + ρ)/(1 − ρ)) / (σ²_w + σ²_c): a
  run of correlated measurements then carries the information of its effective number of independent
  ones, not of its count (the back end treats successive errors as independent).

The **do-no-harm guard** (``guard = true``): when the measurements' errors are mostly (σ²_c ≥ σ²_w)
correlated over about as long as the fit can resolve (a correlation time at least half the search's
bound, a quarter of the longest baseline L) and, over L, that correlated part of their disagreement with
odometry is larger than the odometry's own drift (2σ²_c at least ``guard_ratio`` times s · V_odo(L), s
clipped to [1, ``guard_max_odometry_scale``]: the stated odometry covariance unless a larger scale is
allowed), the data say the measurements' slowly varying errors are not better than odometry over that
window. Their errors then vary more slowly than the window resolves, and what the fit sees of them is a
lower bound (a bias that varies with place, slowly, is mostly invisible to it): the measurements of a
``guard_window_s`` then count as one, each at the larger of its stated and fitted variance (factor
(guard_window_s / step) · max(1, (σ²_w + σ²_c) / stated)). The fused estimate follows odometry and the
measurements correct only what odometry drifts over many windows; they stay in the graph, at the trust
the data support. A measurement is guarded as a whole (one part guarded guards the other: one
regressor makes both). A good regressor whose errors are white or short-correlated is never guarded; a bias
constant over the window is invisible to every part of this (docs/trust.md).

Before the first window is long enough (``min_window_s``), frames keep their stated covariance
(``valid`` False). The per-frame factors go to estimates.csv, a summary to metrics.json (``trust``) and
the report.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.evaluation.trust import (
    MeasurementTrust,
    OnlineTrust,
    PartFit,
    TrustConfig,
    estimate_trust_online,
)
from relocalize.odometry import RelativePoses
from relocalize.replay.config import TrustSettings
from relocalize.types import MeasurementModes, Measurements

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TrustTrack:
    """The factors applied to each frame's stated covariance.

    Attributes:
        settings: what produced them.
        valid: (N,) an estimate existed before the frame (else factors 1).
        position_factor: (N,) factor on the position block (variance units).
        heading_factor: (N,) factor on the heading variance.
        guarded: (N,) the do-no-harm guard raised the frame's covariance.
        online: the estimator's per-frame output (None when trust is off).
    """

    settings: TrustSettings
    valid: NDArray[np.bool_]
    position_factor: FloatArray
    heading_factor: FloatArray
    guarded: NDArray[np.bool_]
    online: OnlineTrust | None

    def summary(self) -> dict[str, Any]:
        """metrics.json's ``trust`` block: settings, how many frames were rescaled or guarded, the median
        factors, and the last window's fit."""
        s = self.settings
        out: dict[str, Any] = {
            "mode": s.mode,
            "guard": s.guard,
            "window_s": s.window_s,
            "min_window_s": s.min_window_s,
            "update_every_s": s.update_every_s,
            "max_baseline_s": s.max_baseline_s,
            "frames": int(self.valid.shape[0]),
            "frames_estimated": int(np.count_nonzero(self.valid)),
            "frames_guarded": int(np.count_nonzero(self.guarded)),
        }
        if np.any(self.valid):
            out["median_position_factor"] = float(np.median(self.position_factor[self.valid]))
            out["median_heading_factor"] = float(np.median(self.heading_factor[self.valid]))
        if self.online is not None and self.online.fits:
            out["last_window"] = _fit_summary(self.online.fits[-1])
        return out


def _fit_summary(fit: MeasurementTrust) -> dict[str, Any]:
    def part(p: PartFit | None) -> dict[str, float] | None:
        if p is None:
            return None
        return {
            "white_variance": p.white_variance,
            "correlated_variance": p.correlated_variance,
            "rho": p.rho,
            "covariance_scale": p.covariance_scale,
            "long_run_inflation": p.long_run_inflation,
            "odometry_scale": p.odometry_scale,
            "stated_variance": p.stated_variance,
        }

    return {
        "utime": [int(fit.window_utime[0]), int(fit.window_utime[1])],
        "measurements": fit.n_measurements,
        "correlation_time_s": fit.correlation_time_s,
        "position": part(fit.position),
        "heading": part(fit.heading),
    }


#: The last few fits, by a digest of their inputs: a sweep replays the same frames with procedures that
#: differ in how they use the fit (mode, guard, strategy), so the fit is made once.
_FITS: dict[str, OnlineTrust] = {}
_FIT_CACHE_SIZE = 4


def _digest(*parts: object) -> str:
    h = hashlib.blake2b(digest_size=16)
    for part in parts:
        if isinstance(part, np.ndarray):
            h.update(str(part.shape).encode())
            h.update(np.ascontiguousarray(part).tobytes())
        else:
            h.update(repr(part).encode())
    return h.hexdigest()


def _part_factor(
    p: PartFit, settings: TrustSettings, step_s: float, *, force_guard: bool = False
) -> tuple[float, bool]:
    """(factor on the stated variance, guarded) for one part's fit; ``step_s`` the measurement step;
    ``force_guard``: guarded whatever this part's own fit says (the other part is)."""
    if p.stated_variance <= 0.0:
        return 1.0, False
    factor = p.covariance_scale if settings.mode != "off" else 1.0
    if settings.mode == "inflate":
        factor *= p.long_run_inflation
    guarded = False
    if settings.guard:
        scale = min(max(p.odometry_scale, 1.0), settings.guard_max_odometry_scale)
        odometry = scale * float(p.odometry_variance[-1])
        correlated = 2.0 * p.correlated_variance
        bound_s = TrustConfig().max_correlation_fraction * settings.max_baseline_s
        tau = -step_s / math.log(p.rho) if 0.0 < p.rho < 1.0 else (math.inf if p.rho >= 1.0 else 0.0)
        slow = tau >= 0.5 * bound_s and p.correlated_variance >= p.white_variance
        if force_guard or (slow and correlated > 0.0 and correlated >= settings.guard_ratio * odometry):
            # The errors vary more slowly than the window resolves, and more than odometry drifts: what
            # the fit sees of them is a lower bound (a slowly varying bias is invisible to it), so the
            # measurements of a guard window count as one, each at the larger of stated and fitted.
            guarded = True
            steps = settings.guard_window_s / step_s
            factor = max(factor, steps * max(1.0, p.covariance_scale))
    if not math.isfinite(factor):
        factor = settings.max_scale
    return float(np.clip(factor, settings.min_scale, settings.max_scale)), guarded


def measurement_trust(frames: Measurements, relative: RelativePoses, settings: TrustSettings) -> TrustTrack:
    """The causal trust factors of every frame (all 1 when trust is off or the log is too short).

    Args:
        frames: the replay's frames (measurements inside odometry coverage), world axes.
        relative: the odometry between consecutive frames (``relocalize.odometry.accumulate``).
        settings: the ``[trust]`` keys.
    """
    n = len(frames)
    ones, no = np.ones(n), np.zeros(n, dtype=bool)
    if not settings.active or n < 3:
        return TrustTrack(settings, no, ones, ones.copy(), no.copy(), None)
    step_s = float(np.median(np.diff(frames.utime))) * 1e-6
    window = max(round(settings.window_s / step_s), 3)
    min_window = min(max(round(settings.min_window_s / step_s), 3), window)
    if n <= min_window:
        warm = np.full(n, float(settings.warmup_factor))
        return TrustTrack(settings, no, warm, warm.copy(), no.copy(), None)
    heading = frames.pose[:, 2]
    full = bool(np.all(np.isfinite(heading)))
    args = (
        frames.utime,
        frames.pose[:, :2],
        frames.covariance if full else frames.covariance[:, :2, :2],
        relative.delta,
        relative.covariance,
    )
    fit_keys = {
        "window": window,
        "min_window": min_window,
        "update_every": max(round(settings.update_every_s / step_s), 1),
        "max_baseline_s": settings.max_baseline_s,
        "max_odometry_scale": settings.max_odometry_scale,
    }
    key = _digest(*args, heading if full else None, repr(sorted(fit_keys.items())))
    online = _FITS.get(key)
    if online is None:
        online = estimate_trust_online(
            *args,
            heading=heading if full else None,
            window=window,
            min_window=min_window,
            update_every=int(fit_keys["update_every"]),
            config=TrustConfig(
                max_baseline_s=settings.max_baseline_s, max_odometry_scale=settings.max_odometry_scale
            ),
        )
        while len(_FITS) >= _FIT_CACHE_SIZE:
            _FITS.pop(next(iter(_FITS)))
        _FITS[key] = online
    per_fit = []
    for fit in online.fits:
        pos, pos_guard = _part_factor(fit.position, settings, fit.step_s)
        head, head_guard = (
            (pos, pos_guard) if fit.heading is None else _part_factor(fit.heading, settings, fit.step_s)
        )
        if pos_guard != head_guard:  # one regressor: a part guarded makes the other guarded too
            pos = _part_factor(fit.position, settings, fit.step_s, force_guard=True)[0]
            if fit.heading is not None:
                head = _part_factor(fit.heading, settings, fit.step_s, force_guard=True)[0]
        per_fit.append((pos, head, pos_guard or head_guard))
    assert online.fit_index is not None
    idx = online.fit_index
    valid = idx >= 0
    table = np.array(per_fit, dtype=np.float64).reshape(-1, 3)
    warm = np.full(n, float(settings.warmup_factor))
    position_factor, heading_factor, guarded = warm, warm.copy(), no.copy()
    position_factor[valid] = table[idx[valid], 0]
    heading_factor[valid] = table[idx[valid], 1]
    guarded[valid] = table[idx[valid], 2] > 0.5
    return TrustTrack(settings, valid, position_factor, heading_factor, guarded, online)


def _scaled(covariance: FloatArray, position_factor: FloatArray, heading_factor: FloatArray) -> FloatArray:
    """D C D with D = diag(√a_pos, √a_pos, √a_head) per row (NaN entries of position-only rows kept)."""
    d = np.stack([np.sqrt(position_factor), np.sqrt(position_factor), np.sqrt(heading_factor)], axis=1)
    return np.asarray(covariance * d[:, :, None] * d[:, None, :], dtype=np.float64)


def apply_trust(frames: Measurements, track: TrustTrack) -> Measurements:
    """``frames`` with each covariance (and each mode's) rescaled by the track's factors."""
    if np.all(track.position_factor == 1.0) and np.all(track.heading_factor == 1.0):
        return frames
    cov = _scaled(frames.covariance, track.position_factor, track.heading_factor)
    modes = frames.modes
    if modes is not None:
        rows = modes.row
        modes = MeasurementModes(
            modes.row,
            modes.mode,
            modes.weight,
            modes.pose,
            _scaled(modes.covariance, track.position_factor[rows], track.heading_factor[rows]),
            name=modes.name,
        )
    return Measurements(frames.utime, frames.pose, cov, name=frames.name, modes=modes)
