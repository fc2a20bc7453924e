"""Max-mixture measurements as switched compiled factors: the factor of the chosen mode in the graph, the
choice re-made from the estimate (docs/backend.md, "Multimodal measurements").

A max-mixture factor (:class:`~relocalize.backend.factors.MaxMixture`) linearized at x is exactly the
Gaussian factor of the component active at x plus a constant, so Gauss–Newton on the mixture is
Gauss–Newton on the active components, re-chosen at every linearization. Evaluating that choice in a
Python ``CustomFactor`` callback at every linearization is what made multimodal measurements slow; here
the graph holds compiled factors instead — the chosen mode's prior factor (full pose or position-only,
as a single-mode measurement's), or for the null component a factor of zero information — and the choice
is re-made outside the solver, vectorized over every mixture measurement at once:

- online (:class:`OnlineMixtures`): after every update, for each mixture measurement still in the
  fixed-lag window, at the updated estimate; a changed choice swaps the factor in the smoother (removed by
  its index, the new one added) in one more update. Once a frame leaves the window its choice is final
  online.
- final smoothing (:func:`rechoose`): Levenberg–Marquardt, then the choice at its solution, the changed
  factors replaced, and again from that solution until no choice changes (at most
  ``MAX_SMOOTHING_ROUNDS`` rounds): a fixed point of the max-mixture objective.

The kernel (when the strategy has one) weighs the chosen mode's Mahalanobis distance, as it weighs a
single-mode measurement's; the modes' constants decide which component is active.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend.factors import MaxMixture, pose_prior_factor, position_prior_factor

FloatArray = NDArray[np.float64]

#: Rounds of Levenberg–Marquardt and re-choice in the final smoothing, at most.
MAX_SMOOTHING_ROUNDS = 10

# Whitens every residual to 0: no information and no error (the null component's factor).
_ZERO_INFORMATION = gtsam.noiseModel.Diagonal.Precisions(np.zeros(3))


@dataclass(frozen=True)
class MixtureTerm:
    """One multimodal measurement on X(``frame``): its components and the kernel of its factors.

    Attributes:
        pose: (K, 3) the modes' means, world axes (θ NaN for position-only modes).
        covariance: (K, 3, 3) their world-axes covariances.
        means, whiteners, constants: the arrays the choice is made on — means with θ 0 for
            position-only modes, whiteners Lᵢ as (K, 3, 3) (a position-only one's 2×2 block, zeros
            elsewhere), constants cᵢ − minⱼ cⱼ.
    """

    frame: int
    mixture: MaxMixture
    kernel: gtsam.noiseModel.mEstimator.Base | None
    pose: FloatArray
    covariance: FloatArray
    means: FloatArray = field(init=False, repr=False)
    whiteners: FloatArray = field(init=False, repr=False)
    constants: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k, d = len(self.mixture), self.mixture.dim
        means = np.array(self.pose, dtype=np.float64).reshape(k, 3)
        means[:, 2] = np.where(np.isfinite(means[:, 2]), means[:, 2], 0.0)
        whiteners = np.zeros((k, 3, 3))
        whiteners[:, :d, :d] = self.mixture.whiteners
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "whiteners", whiteners)
        object.__setattr__(self, "constants", np.asarray(self.mixture.constants, dtype=np.float64))

    def factor(self, mode: int) -> gtsam.NonlinearFactor:
        """The compiled factor of component ``mode`` (−1: the null component, of zero information)."""
        key = X(self.frame)
        if mode < 0:
            return gtsam.PriorFactorPose2(key, gtsam.Pose2(), _ZERO_INFORMATION)
        if self.mixture.full:
            return pose_prior_factor(key, self.pose[mode], self.covariance[mode], self.kernel)
        return position_prior_factor(key, self.pose[mode, :2], self.covariance[mode][:2, :2], self.kernel)

    def choose(self, pose: FloatArray) -> int:
        """The active component at ``pose`` (3,): a mode index, or −1 for the null component."""
        return self.mixture.active_at(np.asarray(pose, dtype=np.float64).reshape(3))[0]


def choose(terms: Sequence[MixtureTerm], poses: FloatArray) -> NDArray[np.int64]:
    """The active component of each term at its pose (``poses`` (N, 3)), vectorized over terms and
    modes: argminᵢ cᵢ + ½‖Lᵢ rᵢ‖², −1 where the null component's constant is smaller. rᵢ is
    Logmap(meanᵢ⁻¹ ∘ x) for a full-pose mode, the world-axes position difference for a position-only one
    (as the factors' residuals)."""
    n = len(terms)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    stack = TermStack()
    for t in terms:
        stack.append(t)
    return stack.choose(np.asarray(poses, dtype=np.float64).reshape(n, 3))


class TermStack:
    """The choice arrays of a sequence of terms, stacked (padded to the most modes; a padded mode's
    constant is +∞), appended at the end and dropped from the front."""

    def __init__(self) -> None:
        self._n, self._k, self._start = 0, 0, 0
        self._means = np.zeros((0, 0, 3))
        self._whiteners = np.zeros((0, 0, 3, 3))
        self._constants = np.zeros((0, 0))
        self._null = np.zeros(0)
        self._full = np.zeros(0, dtype=bool)

    def __len__(self) -> int:
        return self._n - self._start

    def _reserve(self, rows: int, k: int) -> None:
        live = slice(self._start, self._n)
        n = self._n - self._start
        cap = max(2 * (n + 1), 64) if rows > len(self._null) or k > self._k else len(self._null)
        k = max(k, self._k)
        means, whiteners = np.zeros((cap, k, 3)), np.zeros((cap, k, 3, 3))
        constants = np.full((cap, k), np.inf)
        means[:n, : self._k] = self._means[live]
        whiteners[:n, : self._k] = self._whiteners[live]
        constants[:n, : self._k] = self._constants[live]
        null, full = np.zeros(cap), np.zeros(cap, dtype=bool)
        null[:n], full[:n] = self._null[live], self._full[live]
        self._means, self._whiteners, self._constants = means, whiteners, constants
        self._null, self._full = null, full
        self._n, self._k, self._start = n, k, 0

    def append(self, term: MixtureTerm) -> None:
        k = len(term.constants)
        if self._n >= len(self._null) or k > self._k:
            self._reserve(self._n - self._start + 1, k)
        i = self._n
        self._means[i, :k], self._whiteners[i, :k] = term.means, term.whiteners
        self._constants[i] = np.inf
        self._constants[i, :k] = term.constants
        null = term.mixture.null_half_chi2
        self._null[i] = math.inf if null is None else null
        self._full[i] = term.mixture.full
        self._n += 1

    def drop_front(self, count: int) -> None:
        self._start += count

    def keep(self, mask: NDArray[np.bool_]) -> None:
        """Keep only the rows where ``mask`` (one entry per row) is True."""
        live = slice(self._start, self._n)
        n = int(mask.sum())
        for name in ("_means", "_whiteners", "_constants", "_null", "_full"):
            a = getattr(self, name)
            a[:n] = a[live][mask]
        self._start, self._n = 0, n

    def choose(self, poses: FloatArray) -> NDArray[np.int64]:
        """The active component of each row at its pose (``poses`` (rows, 3))."""
        live = slice(self._start, self._n)
        means, full = self._means[live], self._full[live]
        e = _local_coordinates(means, poses)
        if not full.all():
            position = poses[:, None, :] - means
            position[..., 2] = 0.0
            e = np.where(full[:, None, None], e, position)
        w = np.einsum("nkij,nkj->nki", self._whiteners[live], e)
        cost = self._constants[live] + 0.5 * np.einsum("nki,nki->nk", w, w)
        best = np.argmin(cost, axis=1)
        best_cost = np.take_along_axis(cost, best[:, None], axis=1)[:, 0]
        return np.where(self._null[live] < best_cost, -1, best).astype(np.int64)


def _local_coordinates(means: FloatArray, poses: FloatArray) -> FloatArray:
    """Log(meansᵢⱼ⁻¹ ∘ posesᵢ) (n, k, 3) for means (n, k, 3) and poses (n, 3): GTSAM's localCoordinates
    (relocalize.geometry.local_coordinates) in fewer array operations, for the per-update choice."""
    dx = poses[:, None, 0] - means[..., 0]
    dy = poses[:, None, 1] - means[..., 1]
    c, s = np.cos(means[..., 2]), np.sin(means[..., 2])
    tx, ty = c * dx + s * dy, c * dy - s * dx
    w = math.pi - np.remainder(math.pi - (poses[:, None, 2] - means[..., 2]), 2.0 * math.pi)  # (−π, π]
    cw, sw = np.cos(w), np.sin(w)
    small = np.abs(w) < 1e-10
    scale = w / np.where(small, 1.0, (cw - 1.0) ** 2 + sw * sw)
    out = np.empty(means.shape)
    out[..., 0] = np.where(small, tx, scale * (sw * tx - (cw - 1.0) * ty))
    out[..., 1] = np.where(small, ty, scale * ((cw - 1.0) * tx + sw * ty))
    out[..., 2] = w
    return out


@dataclass
class PlacedTerm:
    """A term in a graph: its index (slot) there and the component whose factor is in that slot."""

    term: MixtureTerm
    index: int
    mode: int


def rechoose(terms: Sequence[PlacedTerm], poses: FloatArray) -> list[tuple[PlacedTerm, int]]:
    """The placed terms whose active component at ``poses`` (N, 3, one per term) differs from the one in
    their slot, with the new component (the caller swaps the factors and updates ``mode``)."""
    if not terms:
        return []
    chosen = choose([p.term for p in terms], poses)
    return changed(terms, chosen)


def changed(terms: Sequence[PlacedTerm], chosen: NDArray[np.int64]) -> list[tuple[PlacedTerm, int]]:
    """The terms whose ``chosen`` component differs from the one in their slot, with it."""
    modes = np.array([p.mode for p in terms], dtype=np.int64)
    return [(terms[i], int(chosen[i])) for i in np.flatnonzero(modes != chosen).tolist()]


class OnlineMixtures:
    """The mixture measurements of one online smoother (in frame order), the index of each one's factor
    in it, and their stacked choice arrays."""

    def __init__(self) -> None:
        self.placed: list[PlacedTerm] = []
        self.stack = TermStack()

    def added(self, terms: Sequence[tuple[int, MixtureTerm, int]], indices: Sequence[int]) -> None:
        """Record terms just added: (position in the update's graph, term, mode), with ``indices`` the
        smoother's indices of that update's new factors."""
        for position, term, mode in terms:
            self.placed.append(PlacedTerm(term, int(indices[position]), mode))
            self.stack.append(term)

    def forget_before(self, oldest_frame: int) -> None:
        """Forget the terms on frames before ``oldest_frame`` (their choice is final)."""
        first = 0
        while first < len(self.placed) and self.placed[first].term.frame < oldest_frame:
            first += 1
        if first:
            del self.placed[:first]
            self.stack.drop_front(first)

    def keep(self, mask: NDArray[np.bool_]) -> None:
        """Keep only the terms where ``mask`` is True."""
        self.placed[:] = [p for p, keep in zip(self.placed, mask.tolist(), strict=True) if keep]
        self.stack.keep(mask)


class TermGraph:
    """New factors for the online smoother and the whole-session graph, with the mixture terms among
    them (each with its position in ``graph`` and the component whose factor is there)."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph | None = None) -> None:
        self.graph = gtsam.NonlinearFactorGraph() if graph is None else graph
        self.terms: list[tuple[int, MixtureTerm, int]] = []

    def add(self, factor: gtsam.NonlinearFactor) -> None:
        self.graph.add(factor)

    def add_term(self, term: MixtureTerm, mode: int) -> None:
        """Add ``term`` with the factor of component ``mode``."""
        self.terms.append((int(self.graph.size()), term, mode))
        self.graph.add(term.factor(mode))

    def push_back(self, other: TermGraph) -> None:
        offset = int(self.graph.size())
        self.terms.extend((offset + i, t, m) for i, t, m in other.terms)
        self.graph.push_back(other.graph)
