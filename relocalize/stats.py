"""χ² quantiles without scipy.stats, whose import (about a second) the back end and the replay metrics
would otherwise pay on every run: the same function scipy.stats.chi2.ppf evaluates, bit for bit."""

from __future__ import annotations

from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray


@overload
def chi2_quantile(probability: float, dof: float) -> float: ...
@overload
def chi2_quantile(probability: ArrayLike, dof: ArrayLike) -> NDArray[np.float64]: ...
def chi2_quantile(probability: ArrayLike, dof: ArrayLike) -> float | NDArray[np.float64]:
    """The χ²(``dof``) quantile at ``probability`` in (0, 1), broadcast over arrays of either:
    scipy.stats.chi2.ppf's value, 2·P⁻¹(dof/2, p) with P the regularized lower incomplete gamma function."""
    from scipy.special import gammaincinv

    half_dof = np.asarray(dof, dtype=np.float64) / 2.0
    value = 2.0 * gammaincinv(half_dof, np.asarray(probability, dtype=np.float64))
    return float(value) if np.ndim(value) == 0 else np.asarray(value, dtype=np.float64)
