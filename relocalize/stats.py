"""χ² quantiles in plain Python and numpy, without scipy: importing scipy.special (which scipy.stats
needs too) costs a replay about a second before its first frame, for a dozen numbers. The values agree
with scipy.stats.chi2.ppf within 1e-11 relative for probabilities in [1e-6, 1 − 1e-6] and any dof from
0.5 to 5000 (tests/test_stats.py); nearer 0 or 1 the float input itself holds fewer digits.

The quantile x of χ²(k) at probability p solves P(k/2, x/2) = p, with P the regularized lower incomplete
gamma function, evaluated by its power series below a + 1 and by its continued fraction (modified
Lentz) above, as in Numerical Recipes §6.2; the root is found by Newton steps from the Wilson–Hilferty
approximation, kept inside a bracket that bisection tightens when a step leaves it.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

_EPS = 1e-16
_TINY = 1e-300


def _log_prefactor(a: float, x: float) -> float:
    """log(x^a e^{−x} / Γ(a))."""
    return a * math.log(x) - x - math.lgamma(a)


def regularized_lower_gamma(a: float, x: float) -> float:
    """P(a, x) = γ(a, x) / Γ(a) for a > 0, x ≥ 0."""
    if x <= 0.0:
        return 0.0
    if x < a + 1.0:
        term = total = 1.0 / a
        n = a
        for _ in range(100_000):
            n += 1.0
            term *= x / n
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        return min(1.0, total * math.exp(_log_prefactor(a, x)))
    return 1.0 - _upper_gamma_fraction(a, x)


def _upper_gamma_fraction(a: float, x: float) -> float:
    """Q(a, x) = 1 − P(a, x) by its continued fraction, for x ≥ a + 1."""
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, 100_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return math.exp(_log_prefactor(a, x)) * h


@lru_cache(maxsize=4096)  # the back end asks for the same few (p, dof) pairs every frame
def _scalar_quantile(p: float, dof: float) -> float:
    if not (dof > 0.0 and math.isfinite(dof)):
        return math.nan
    if not 0.0 <= p <= 1.0:
        return math.nan
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return math.inf
    a = dof / 2.0
    # Wilson–Hilferty start, in the variable y = x / 2 of P(a, y).
    z = _normal_quantile(p)
    h = 2.0 / (9.0 * dof)
    y = max(a * (1.0 - h + z * math.sqrt(h)) ** 3, 1e-8 * a) if dof > 0.5 else a * p ** (1.0 / a)
    lo, hi = 0.0, math.inf
    for _ in range(200):
        f = regularized_lower_gamma(a, y) - p
        if f < 0.0:
            lo = y
        else:
            hi = y
        density = math.exp(_log_prefactor(a, y)) / y
        step = f / density if density > 0.0 else math.inf
        candidate = y - step
        if not (lo < candidate < hi) or not math.isfinite(candidate):
            candidate = (lo + hi) / 2.0 if math.isfinite(hi) else max(2.0 * y, y + 1.0)
        if abs(candidate - y) <= 4.0 * _EPS * max(abs(y), _TINY):
            y = candidate
            break
        y = candidate
    return 2.0 * y


def _normal_quantile(p: float) -> float:
    """The standard normal quantile, Acklam's rational approximation refined by one Halley step."""
    if p <= 0.0 or p >= 1.0:
        return math.copysign(math.inf, p - 0.5)
    a = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02,
         1.383577518672690e02, -3.066479806614716e01, 2.506628277459239e00)  # fmt: skip
    b = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02,
         6.680131188771972e01, -1.328068155288572e01)  # fmt: skip
    c = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00,
         -2.549732539343734e00, 4.374664141464968e00, 2.938163982698783e00)  # fmt: skip
    d = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
    if p < 0.02425:
        q = math.sqrt(-2.0 * math.log(p))
        x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0
        )
    elif p > 1.0 - 0.02425:
        q = math.sqrt(-2.0 * math.log(1.0 - p))
        x = -(((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0
        )
    else:
        q = p - 0.5
        r = q * q
        x = (
            (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5])
            * q
            / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
        )
    e = 0.5 * math.erfc(-x / math.sqrt(2.0)) - p
    u = e * math.sqrt(2.0 * math.pi) * math.exp(x * x / 2.0)
    return x - u / (1.0 + x * u / 2.0)


@overload
def chi2_quantile(probability: float, dof: float) -> float: ...
@overload
def chi2_quantile(probability: ArrayLike, dof: ArrayLike) -> NDArray[np.float64]: ...
def chi2_quantile(probability: ArrayLike, dof: ArrayLike) -> float | NDArray[np.float64]:
    """The χ²(``dof``) quantile at ``probability`` in [0, 1], broadcast over arrays of either
    (scipy.stats.chi2.ppf's value within 1e-11 relative; NaN outside the domain, as scipy gives)."""
    p, k = np.broadcast_arrays(np.asarray(probability, dtype=np.float64), np.asarray(dof, dtype=np.float64))
    value = np.array(
        [_scalar_quantile(float(pi), float(ki)) for pi, ki in zip(p.ravel(), k.ravel(), strict=True)]
    )
    value = value.reshape(p.shape)
    return float(value) if value.ndim == 0 else value
