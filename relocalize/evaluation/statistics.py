"""evo's error statistics: rmse, mean, median, std (population, ddof 0), min, max, sse."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from relocalize.errors import DataError

STATISTICS: tuple[str, ...] = ("rmse", "mean", "median", "std", "min", "max", "sse")


@dataclass(frozen=True)
class Statistics:
    """Statistics of an error vector e of length n, as evo computes them (``evo.core.metrics``).

    Attributes:
        rmse: √(mean(e²)).
        mean: mean(e).
        median: numpy's median.
        std: population standard deviation (ddof = 0).
        min: min(e).
        max: max(e).
        sse: Σ e².
        n: number of errors.
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        """Plain floats (and ``n``), JSON-serialisable."""
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "sse": self.sse,
            "n": self.n,
        }

    def __getitem__(self, key: str) -> float:
        if key not in STATISTICS:
            raise KeyError(f"unknown statistic {key!r}; expected one of {STATISTICS}")
        return float(getattr(self, key))


def compute_statistics(errors: ArrayLike, *, what: str = "errors") -> Statistics:
    """Statistics of a 1-D error vector.

    Args:
        errors: (n,) finite values, n ≥ 1.
        what: name used in error messages.

    Raises:
        DataError: empty or non-finite input.
    """
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise DataError(f"{what}: no values to compute statistics of")
    if not np.all(np.isfinite(e)):
        raise DataError(f"{what}: value {int(np.flatnonzero(~np.isfinite(e))[0])} is not finite")
    sq = e * e
    return Statistics(
        rmse=float(np.sqrt(np.mean(sq))),
        mean=float(np.mean(e)),
        median=float(np.median(e)),
        std=float(np.std(e)),
        min=float(np.min(e)),
        max=float(np.max(e)),
        sse=float(np.sum(sq)),
        n=int(e.size),
    )
