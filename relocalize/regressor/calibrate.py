"""Calibration of predicted covariances and the consistency statistics (NEES, χ² coverage).

Position (2 dof) and heading (1 dof) get separate scale factors, fitted on a validation split so that
each part's NEES matches its χ² distribution, robustly to the heavy tails a regressor's errors have (a
few look-alike places give huge errors). Two statistics (``train.calibration``):

- ``median`` (default): the median NEES equals the χ² median. A gross error moves it no more than any
  other frame, but it ignores *how many* frames lie far out: where a third of the frames are gross
  errors whose covariance is large but not large enough, the fit follows the good two thirds alone.
- ``winsorized``: the mean of min(NEES / s, c) equals E[min(X, c)] for X ~ χ²ₖ, with c the χ²ₖ
  quantile ``WINSOR_LEVEL``: one frame moves the mean by at most c / N, however wrong it is, yet a
  share of frames outside c counts with that share.

The scales multiply the position block, the heading variance, and (by their geometric mean) the cross
terms.

A ``mixture`` head (a distribution over places and heading bins) is calibrated in its own terms instead
(``likelihood``, the default for it): a place temperature, a heading temperature (temperature scaling,
Guo et al. 2017) and the within-place variance, fitted by maximum likelihood of the validation poses
under the mixture (:func:`fit_mixture_likelihood`). The covariance is then the calibrated mixture's
second moment about the predicted pose, with scales 1. The χ² statistics above do not suit it: where a
tenth of an image's probability lies on a look-alike place 80 m away, the honest second moment is wide
while the error is usually small, so its NEES is far below χ² for most frames and far above it for the
few whose far place was the true one — a median match shrinks every such covariance until the gross
errors are 100× outside. The likelihood is robust in the way the issue of heavy tails needs: a frame
whose true place has little probability costs the log of that probability, not the square of its error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, special, stats

from relocalize.errors import ConfigError, DataError
from relocalize.geometry import wrap_angle
from relocalize.types import FloatArray

COVERAGE_LEVELS: tuple[float, ...] = (0.68, 0.95, 0.99)
#: the χ² statistics of :func:`fit_calibration`.
CALIBRATION_STATISTICS: tuple[str, ...] = ("median", "winsorized")
#: every value of ``train.calibration``: ``auto`` is ``likelihood`` for a mixture head, else ``median``.
CALIBRATION_CHOICES: tuple[str, ...] = ("auto", "median", "winsorized", "likelihood")
#: χ² quantile at which the ``winsorized`` statistic caps each frame's NEES.
WINSOR_LEVEL = 0.99


def pose_errors(mean: FloatArray, truth: FloatArray) -> FloatArray:
    """(N, 3) errors (x̂ − x, ŷ − y, wrap(θ̂ − θ)) in metres and radians."""
    e = np.asarray(mean, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def nees_parts(error: FloatArray, covariance: FloatArray) -> dict[str, FloatArray]:
    """Per-frame NEES of the position block (2 dof), heading (1 dof) and the full pose (3 dof).

    Args:
        error: (N, 3) errors; covariance: (N, 3, 3) world axes.
    """
    if error.shape[0] != covariance.shape[0]:
        raise DataError(f"{error.shape[0]} errors but {covariance.shape[0]} covariances")
    ep = error[:, :2, None]
    pos = (np.transpose(ep, (0, 2, 1)) @ np.linalg.solve(covariance[:, :2, :2], ep))[:, 0, 0]
    head = error[:, 2] ** 2 / covariance[:, 2, 2]
    e = error[:, :, None]
    full = (np.transpose(e, (0, 2, 1)) @ np.linalg.solve(covariance, e))[:, 0, 0]
    return {"position": pos, "heading": head, "pose": full}


def fit_calibration(
    error: FloatArray, covariance: FloatArray, statistic: str = "median"
) -> tuple[float, float]:
    """Scales (a, b) for the position block and the heading variance such that the position NEES matches
    χ²₂ and the heading NEES χ²₁ by ``statistic`` (``median`` or ``winsorized``, module docstring)."""
    if error.shape[0] < 2:
        raise DataError(f"calibration needs at least 2 validation frames, got {error.shape[0]}")
    if statistic not in CALIBRATION_STATISTICS:
        raise DataError(f"calibration statistic must be one of {CALIBRATION_STATISTICS}, got {statistic!r}")
    parts = nees_parts(error, covariance)
    fit = _median_scale if statistic == "median" else _winsorized_scale
    a = fit(parts["position"], 2)
    b = fit(parts["heading"], 1)
    return max(a, 1e-12), max(b, 1e-12)


def _median_scale(nees: FloatArray, dof: int) -> float:
    return float(np.median(nees) / stats.chi2.ppf(0.5, dof))


def _winsorized_scale(nees: FloatArray, dof: int) -> float:
    """The s with mean(min(nees / s, c)) = E[min(X, c)], X ~ χ²_dof, c its ``WINSOR_LEVEL`` quantile."""
    c = float(stats.chi2.ppf(WINSOR_LEVEL, dof))
    # E[min(X, c)] = E[X; X ≤ c] + c P(X > c), and E[X; X ≤ c] = dof · F_{dof+2}(c)
    target = dof * float(stats.chi2.cdf(c, dof + 2)) + c * (1.0 - WINSOR_LEVEL)
    values = np.asarray(nees, dtype=np.float64)

    def excess(log_s: float) -> float:
        return float(np.mean(np.minimum(values / np.exp(log_s), c))) - target

    # the mean is non-increasing in s: from c (every frame capped) down to 0
    lo, hi = np.log(max(values.min(), 1e-300)) - 10.0, np.log(max(values.max(), 1e-300)) + 10.0
    if excess(hi) >= 0.0:  # every NEES is (numerically) zero
        return float(np.exp(lo))
    return float(np.exp(optimize.brentq(excess, lo, hi, xtol=1e-10)))


def resolve_statistic(statistic: str, head: str) -> str:
    """``train.calibration`` for a model of ``head``: ``auto`` → ``likelihood`` (mixture) or ``median``;
    ``likelihood`` refused for a Gaussian head (its likelihood fit is the plain mean NEES match)."""
    if statistic not in CALIBRATION_CHOICES:
        raise ConfigError(f"calibration statistic must be one of {CALIBRATION_CHOICES}, got {statistic!r}")
    if statistic == "auto":
        return "likelihood" if head == "mixture" else "median"
    if statistic == "likelihood" and head != "mixture":
        raise ConfigError(
            f"the likelihood calibration fits a mixture head's temperatures; a {head!r} head takes median "
            "or winsorized (for a Gaussian its likelihood fit is the plain mean NEES match)"
        )
    return statistic


def _mixture_geometry(
    centres: FloatArray, bins: FloatArray, truth: FloatArray
) -> tuple[FloatArray, NDArray[np.intp]]:
    """(N, K) squared distances (m²) of the true positions to the places and (N,) the heading bin nearest
    each true heading."""
    d2 = ((np.asarray(centres, dtype=np.float64) - truth[:, None, :2]) ** 2).sum(-1)
    nearest = np.abs(wrap_angle(np.asarray(bins)[None, :] - truth[:, 2:3])).argmin(axis=1)
    return d2, nearest


def _place_loglik(place_logp: FloatArray, d2: FloatArray, t_place: float, var_m2: float) -> FloatArray:
    """(N,) log density (per m²) of the true positions under Σₖ softmax(ℓ / T)ₖ N(cₖ, var·I)."""
    lg = special.log_softmax(place_logp / t_place, axis=1) - d2 / (2 * var_m2) - np.log(2 * np.pi * var_m2)
    return np.asarray(special.logsumexp(lg, axis=1))


def _heading_loglik(heading_logp: FloatArray, nearest: NDArray[np.intp], t_heading: float) -> FloatArray:
    """(N,) log probability of the true heading's bin under the tempered softmax of the bin scores."""
    q = special.log_softmax(heading_logp / t_heading, axis=1)
    return np.asarray(q[np.arange(q.shape[0]), nearest])


def mixture_log_likelihood(
    place_logp: FloatArray,
    centres: FloatArray,
    heading_logp: FloatArray,
    bins: FloatArray,
    truth: FloatArray,
    floor_m2: float,
    calibration: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> dict[str, FloatArray]:
    """Per-frame log-likelihood of the true poses under a place-and-heading mixture tempered by
    ``calibration`` (place temperature, heading temperature, within-place variance factor; ones: the
    network's own mixture) — the quantity :func:`fit_mixture_likelihood` maximises.

    Args: as :func:`fit_mixture_likelihood`.

    Returns:
        ``position`` (N,) log density per m² of the true position, ``heading`` (N,) log probability of
        the true heading's bin.
    """
    logp = np.asarray(place_logp, dtype=np.float64)
    d2, nearest = _mixture_geometry(centres, bins, truth)
    t_place, t_heading, factor = calibration
    hlogp = np.asarray(heading_logp, dtype=np.float64)
    return {
        "position": _place_loglik(logp, d2, t_place, floor_m2 * factor),
        "heading": _heading_loglik(hlogp, nearest, t_heading),
    }


def mixture_region_levels(
    place_logp: FloatArray,
    centres: FloatArray,
    heading_logp: FloatArray,
    bins: FloatArray,
    truth: FloatArray,
    floor_m2: float,
    calibration: tuple[float, float, float] = (1.0, 1.0, 1.0),
    *,
    samples: int = 4000,
    seed: int = 0,
) -> dict[str, FloatArray]:
    """Per frame, the probability mass of the tempered mixture's smallest (highest-density) region that
    still holds the true pose: for a calibrated mixture these levels are uniform on [0, 1], so the share
    of frames at or below 0.68 is the hit rate of its 68 % regions.

    The position region's mass is a Monte Carlo estimate over ``samples`` draws per frame (standard
    error ≤ 0.5 / √samples); the heading's is exact over the bins, the true bin's tie share drawn
    uniformly (the randomised PIT of a discrete distribution), both seeded by ``seed``.

    Args: as :func:`mixture_log_likelihood`.

    Returns:
        ``position`` (N,) and ``heading`` (N,) levels in [0, 1].
    """
    rng = np.random.default_rng(seed)
    logp = np.asarray(place_logp, dtype=np.float64)
    centres = np.asarray(centres, dtype=np.float64)
    t_place, t_heading, factor = calibration
    var = floor_m2 * factor
    weights = special.softmax(logp / t_place, axis=1)
    d2, nearest = _mixture_geometry(centres, bins, truth)
    at_truth = _place_loglik(logp, d2, t_place, var)
    position = np.empty(truth.shape[0])
    for i in range(truth.shape[0]):
        k = rng.choice(weights.shape[1], size=samples, p=weights[i] / weights[i].sum())
        draws = centres[i, k] + np.sqrt(var) * rng.standard_normal((samples, 2))
        d2_draws = ((draws[:, None, :] - centres[i][None]) ** 2).sum(-1)  # (S, K)
        at_draws = _place_loglik(np.repeat(logp[i : i + 1], samples, axis=0), d2_draws, t_place, var)
        position[i] = np.mean(at_draws > at_truth[i])
    q = special.softmax(np.asarray(heading_logp, dtype=np.float64) / t_heading, axis=1)
    q_true = q[np.arange(q.shape[0]), nearest]
    above = np.where(q > q_true[:, None], q, 0.0).sum(axis=1)
    tied = np.where(q == q_true[:, None], q, 0.0).sum(axis=1)
    heading = above + rng.uniform(size=q.shape[0]) * tied
    return {"position": position, "heading": heading}


def fit_mixture_likelihood(
    place_logp: FloatArray,
    centres: FloatArray,
    heading_logp: FloatArray,
    bins: FloatArray,
    truth: FloatArray,
    floor_m2: float,
) -> tuple[float, float, float]:
    """Place temperature, heading temperature and within-place variance factor that maximise the
    validation poses' mean log-likelihood under a place-and-heading mixture
    (:func:`mixture_log_likelihood`).

    The position density is Σₖ softmax(ℓ / T)ₖ N(x; cₖ, f·floor·I); the heading's is the tempered
    softmax of the bin scores at the bin nearest θ (piecewise constant over the bins).

    Args:
        place_logp: (N, K) log-probabilities of the (N, K, 2) world places ``centres``.
        heading_logp: (N, H) log-probabilities of the (H,) heading ``bins`` (radians).
        truth: (N, 3) validation poses.
        floor_m2: the within-place variance per axis before calibration.

    Returns:
        (T_place, T_heading, f), each within [1e-3, 1e3].
    """
    n = truth.shape[0]
    if n < 2:
        raise DataError(f"calibration needs at least 2 validation frames, got {n}")
    if not floor_m2 > 0:
        raise DataError(f"the within-place variance must be positive, got {floor_m2}")
    logp = np.asarray(place_logp, dtype=np.float64)
    d2, nearest = _mixture_geometry(centres, bins, truth)
    hlogp = np.asarray(heading_logp, dtype=np.float64)

    def place_nll(v: FloatArray) -> float:
        return float(-_place_loglik(logp, d2, np.exp(v[0]), floor_m2 * np.exp(v[1])).mean())

    def heading_nll(v: float) -> float:
        return float(-_heading_loglik(hlogp, nearest, np.exp(v)).mean())

    lo, hi = np.log(1e-3), np.log(1e3)
    place = optimize.minimize(
        place_nll, np.zeros(2), method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-8}
    )
    heading = optimize.minimize_scalar(
        heading_nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5}
    )
    v = np.clip(np.append(place.x, heading.x), lo, hi)
    if not np.all(np.isfinite(v)):
        raise DataError(f"the mixture likelihood fit did not converge on {n} validation frames")
    return float(np.exp(v[0])), float(np.exp(v[2])), float(np.exp(v[1]))


def apply_calibration(covariance: FloatArray, scales: tuple[float, float]) -> FloatArray:
    """(N, 3, 3) covariances with the position block × a, heading × b, cross terms × √(ab)."""
    s = np.sqrt(np.array([scales[0], scales[0], scales[1]]))
    return np.asarray(covariance) * s[None, :, None] * s[None, None, :]


def consistency(error: FloatArray, covariance: FloatArray) -> dict[str, float]:
    """Mean and median NEES of each part and the fraction of frames inside the 68/95/99 % χ² regions."""
    out: dict[str, float] = {}
    dofs = {"position": 2, "heading": 1, "pose": 3}
    for name, values in nees_parts(error, covariance).items():
        out[f"{name}_nees_mean"] = float(np.mean(values))
        out[f"{name}_nees_median"] = float(np.median(values))
        for level in COVERAGE_LEVELS:
            bound = stats.chi2.ppf(level, dofs[name])
            out[f"{name}_coverage_{round(level * 100)}"] = float(np.mean(values <= bound))
    return out
