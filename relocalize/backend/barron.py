"""Robust kernels whose parameter follows the measurement's dimension and the data.

Two pieces, both selectable through :class:`~relocalize.backend.strategies.BackendConfig` and neither a
preset's default:

- **Dof-aware thresholds** (``backend.kernel_probability = p``): the kernel's tuning constant is a χ²
  probability of the measurement's own dimension d (2 position-only, 3 full pose): Φ = χ²_d(p) for DCS
  (which compares Φ with the squared whitened norm), c = √χ²_d(p) for the kernels whose constant is on
  the norm (Huber, Cauchy, Geman–McClure, Barron). With DCS's fixed Φ = 1 a 3-dof inlier, whose χ²
  averages 3, is down-weighted 80 % of the time; with Φ = χ²₃(0.95) = 7.81 only 5 % are.
- **Barron's general loss** (J. T. Barron, "A General and Adaptive Robust Loss Function", CVPR 2019),
  ρ(x; α, c) = |α−2|/α · (((x/c)²/|α−2| + 1)^{α/2} − 1), with the limits ρ = ½(x/c)² at α = 2 (Gaussian),
  log(½(x/c)² + 1) at α = 0 (Cauchy), 1 − exp(−½(x/c)²) at α = −∞ (Welsch); α = 1 is a smoothed L1,
  α = −2 Geman–McClure. Its IRLS weight is w(x) = ρ'(x)/x = ((x/c)²/|α−2| + 1)^{α/2−1} / c².
  The **adaptive** shape follows Chebrolu et al. ("Adaptive Robust Kernels for Non-Linear Least Squares
  Problems", RA-L 2021): α is the maximum-likelihood shape of the truncated density of the whitened
  innovation norms (:func:`fit_barron_alpha`).

The factor graph minimises c²·ρ(x; α, c) (:func:`barron_kernel`): scaled by c² so that the kernel's weight
at a zero residual is 1, as every other kernel of the project (at α = 2 the factor is then exactly the
Gaussian one, whatever c). The fit uses the likelihood that cost implies, exp(−c²ρ); at c = 1 this is
Barron's and Chebrolu's density exp(−ρ) exactly, and for c ≠ 1 it keeps α = 2 the unit-variance Gaussian
that whitened inlier norms follow (exp(−ρ) at α = 2 would be a Gaussian of σ = c).
"""

from __future__ import annotations

import functools
import math
from typing import SupportsFloat, SupportsIndex

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from relocalize.backend.factors import make_kernel
from relocalize.backend.strategies import BackendConfig
from relocalize.errors import ConfigError, DataError
from relocalize.stats import chi2_quantile

FloatArray = NDArray[np.float64]

#: Kernels whose threshold is on the squared whitened norm (Φ); every other kernel's is on the norm.
SQUARED_THRESHOLD_KERNELS: tuple[str, ...] = ("dcs",)
#: The Barron kernels: a fixed shape ``backend.barron_alpha``, or the shape fitted to the data.
BARRON_KERNELS: tuple[str, ...] = ("barron", "adaptive-barron")
#: Spacing of the α grid of :func:`fit_barron_alpha` (refined by a parabola through the best three).
ALPHA_STEP = 0.02
#: Points of the quadrature of the normaliser over r ∈ [0, r_max] (Simpson's rule: odd).
QUADRATURE_POINTS = 2001


def dof_kernel_threshold(kernel: str, probability: float, dim: int) -> float:
    """The tuning constant of ``kernel`` for a measurement of dimension ``dim`` (2 or 3): χ²_d(p) for DCS,
    √χ²_d(p) for a kernel whose constant is on the whitened norm.

    Raises:
        ConfigError: ``probability`` outside (0, 1), a dimension other than 2 or 3, or the kernel "none".
    """
    if not 0.0 < probability < 1.0:
        raise ConfigError(f"backend.kernel_probability must be in (0, 1), got {probability!r}")
    if dim not in (2, 3):
        raise ConfigError(f"a measurement's dimension is 2 or 3, got {dim!r}")
    if kernel == "none":
        raise ConfigError("backend.kernel_probability needs a robust kernel; backend.kernel is 'none'")
    q = chi2_quantile(probability, dim)
    return q if kernel in SQUARED_THRESHOLD_KERNELS else math.sqrt(q)


def barron_loss(x: ArrayLike, alpha: float, c: float) -> FloatArray:
    """Barron's ρ(x; α, c) of residuals ``x`` (any shape, whitened units) for a real α or −∞: the α = 0,
    α = 2 and α = −∞ limits exact, the general form evaluated without cancellation near them (expm1,
    log1p)."""
    _check_shape(alpha, c)
    z = (np.asarray(x, dtype=np.float64) / c) ** 2
    if alpha == 2.0:
        return 0.5 * z
    if alpha == 0.0:
        return np.log1p(0.5 * z)
    if alpha == -math.inf:
        return -np.expm1(-0.5 * z)
    b = abs(alpha - 2.0)
    return (b / alpha) * np.expm1(0.5 * alpha * np.log1p(z / b))


def barron_weight(x: ArrayLike, alpha: float, c: float) -> FloatArray:
    """Barron's IRLS weight ρ'(x)/x = ((x/c)²/|α−2| + 1)^{α/2−1} / c² of residuals ``x`` (any shape)."""
    _check_shape(alpha, c)
    z = (np.asarray(x, dtype=np.float64) / c) ** 2
    if alpha == 2.0:
        return np.full_like(z, 1.0 / c**2)
    if alpha == 0.0:
        return 1.0 / (c**2 * (0.5 * z + 1.0))
    if alpha == -math.inf:
        return np.exp(-0.5 * z) / c**2
    b = abs(alpha - 2.0)
    return np.exp((0.5 * alpha - 1.0) * np.log1p(z / b)) / c**2


def _check_shape(alpha: float, c: float) -> None:
    if math.isnan(alpha) or alpha == math.inf:
        raise ConfigError(f"Barron's shape α must be a number or −inf, got {alpha!r}")
    if not (c > 0 and math.isfinite(c)):
        raise ConfigError(f"Barron's scale c must be positive and finite, got {c!r}")


def barron_kernel(alpha: float, c: float) -> gtsam.noiseModel.mEstimator.Custom:
    """Barron's loss as a gtsam m-estimator on the whitened error norm: loss c²ρ(x; α, c), weight
    c²·w(x) (1 at x = 0; the constant 1 at α = 2)."""
    _check_shape(alpha, c)
    scale = c * c

    def weight(error: SupportsFloat | SupportsIndex) -> float:
        return scale * float(barron_weight(abs(float(error)), alpha, c))

    def loss(error: SupportsFloat | SupportsIndex) -> float:
        return scale * float(barron_loss(abs(float(error)), alpha, c))

    return gtsam.noiseModel.mEstimator.Custom.Create(weight, loss, name=f"Barron(alpha={alpha:g}, c={c:g})")


def barron_noise_model(alpha: float, c: float, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Robust:
    """``base`` (a Gaussian noise model) wrapped in :func:`barron_kernel`."""
    return gtsam.noiseModel.Robust.Create(barron_kernel(alpha, c), base)


def fit_barron_alpha(norms: ArrayLike, dim: int, c: float, r_max: float, alpha_min: float = -10.0) -> float:
    """The maximum-likelihood shape α ∈ [``alpha_min``, 2] of whitened innovation norms ``norms`` (n,)
    of ``dim``-dimensional residuals (2 or 3), under the truncated radial Barron density

        p(r | α) = r^{d−1} exp(−c²ρ(r; α, c)) / Z(α),  r ∈ [0, r_max],  Z(α) = ∫₀^{r_max} r^{d−1} e^{−c²ρ} dr

    (r^{d−1}: the χ_d radial factor, so that at α = 2 the density is χ_d truncated at r_max). Z is
    computed by Simpson's rule per α on a grid of spacing :data:`ALPHA_STEP`, refined by a parabola
    through the best three. Use the innovations *before* the update (post-fit residuals are shrunk by
    the fusion and would make every α look too Gaussian).

    Why the likelihood and not the summed loss: ρ(x; α, c) decreases monotonically as α decreases, for
    every x, so Σ ρ(rᵢ; α) alone is minimised by α → −∞ (every residual counted as an outlier). The
    normaliser Z(α) grows as α decreases (a flatter density spreads its mass over [0, r_max]), and the
    N log Z(α) term is what makes inliers' concentration evidence for a large α. The truncation is what
    makes Z finite for α ≤ 0 (ρ is then bounded or logarithmic, and r^{d−1} e^{−ρ} is not integrable on
    [0, ∞)); the gate's √χ²_d(p) is the natural r_max for innovations that passed the gate.

    Raises:
        DataError: no norms, a norm that is not finite or outside [0, r_max].
        ConfigError: a dimension other than 2 or 3, c or r_max not positive, alpha_min not below 2.
    """
    r = np.asarray(norms, dtype=np.float64).reshape(-1)
    if dim not in (2, 3):
        raise ConfigError(f"a measurement's dimension is 2 or 3, got {dim!r}")
    if not (r_max > 0 and math.isfinite(r_max)):
        raise ConfigError(f"r_max must be positive and finite, got {r_max!r}")
    if not (math.isfinite(alpha_min) and alpha_min < 2.0 - 2 * ALPHA_STEP):
        raise ConfigError(f"alpha_min must be finite and below 2, got {alpha_min!r}")
    _check_shape(0.0, c)
    if r.size == 0:
        raise DataError("fit_barron_alpha: no innovation norms to fit")
    bad = np.flatnonzero(~(np.isfinite(r) & (r >= 0.0) & (r <= r_max)))
    if bad.size:
        raise DataError(
            f"fit_barron_alpha: norm {bad[0]} is {float(r[bad[0]])!r}, "
            f"expected a finite value in [0, {r_max:g}]"
        )
    alphas, log_z = _log_normalisers(dim, float(c), float(r_max), float(alpha_min))
    nll = np.array([c * c * float(np.sum(barron_loss(r, a, c))) for a in alphas]) + r.size * log_z
    return _parabolic_minimum(alphas, nll)


@functools.lru_cache(maxsize=64)
def _log_normalisers(dim: int, c: float, r_max: float, alpha_min: float) -> tuple[FloatArray, FloatArray]:
    """(α grid from ``alpha_min`` to 2, log Z(α) on it): Simpson's rule over r ∈ [0, r_max]."""
    n = max(2, round((2.0 - alpha_min) / ALPHA_STEP))
    alphas = np.linspace(alpha_min, 2.0, n + 1)
    r = np.linspace(0.0, r_max, QUADRATURE_POINTS)
    simpson = np.ones(QUADRATURE_POINTS)
    simpson[1:-1:2], simpson[2:-1:2] = 4.0, 2.0
    simpson *= (r[1] - r[0]) / 3.0
    radial = r ** (dim - 1)
    log_z = np.array(
        [math.log(float(np.sum(simpson * radial * np.exp(-c * c * barron_loss(r, a, c))))) for a in alphas]
    )
    alphas.setflags(write=False)
    log_z.setflags(write=False)
    return alphas, log_z


def _parabolic_minimum(x: FloatArray, y: FloatArray) -> float:
    """The minimiser of ``y`` on the grid ``x``, refined by the vertex of the parabola through the best
    point and its neighbours (kept inside them); an end point of the grid is returned as is."""
    i = int(np.argmin(y))
    if i == 0 or i == len(x) - 1:
        return float(x[i])
    y0, y1, y2 = float(y[i - 1]), float(y[i]), float(y[i + 1])
    curvature = y0 - 2.0 * y1 + y2
    if not curvature > 0:
        return float(x[i])
    h = float(x[i + 1] - x[i])
    return float(x[i] + 0.5 * h * (y0 - y2) / curvature)


def kernel_for(
    config: BackendConfig, dim: int, alpha: float | None = None
) -> gtsam.noiseModel.mEstimator.Base | None:
    """The robust kernel of a ``dim``-dimensional measurement factor (2 or 3) under a resolved config:
    the threshold from ``backend.kernel_probability`` when set (:func:`dof_kernel_threshold`), else
    ``backend.kernel_threshold``; for the Barron kernels the shape ``alpha`` (the fitted one, for
    ``adaptive-barron``) or else ``backend.barron_alpha``. None for the kernel "none".

    Raises:
        ConfigError: an unresolved config (no kernel, or no threshold for a robust kernel).
    """
    kernel = config.kernel
    if kernel is None:
        raise ConfigError("kernel_for needs a resolved BackendConfig (see resolve_backend)")
    if kernel == "none":
        return None
    if config.kernel_probability is not None:
        threshold = dof_kernel_threshold(kernel, config.kernel_probability, dim)
    elif config.kernel_threshold is not None:
        threshold = config.kernel_threshold
    else:
        raise ConfigError(f"backend.kernel {kernel!r} has no threshold; resolve the config first")
    if kernel in BARRON_KERNELS:
        return barron_kernel(config.barron_alpha if alpha is None else alpha, threshold)
    return make_kernel(kernel, threshold)
