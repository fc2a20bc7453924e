"""Measurement trust estimated from the data, without ground truth: how far to believe the measurements.

Odometry is locally precise, so the measurements' own error statistics show in how they disagree with
it. For a baseline of L measurement steps and each measurement i, the disagreement is

    e_i(L) = (z_{i+L} − z_i) − R_b (o_{i+L} − o_i)

with z the measured positions (world axes), o the odometry integrated over the fitted window (its own
frame) and R_b the rotation world ← odometry fitted to the positions of i's rotation block (a 2-D
Procrustes fit; the odometry's heading drift within a block is not modelled, so a block should be short
compared with that drift). With measurement errors ε = w + c, w white of per-axis variance σ²_w and c an
AR(1) process per measurement step (c_{k+1} = ρ c_k + u, stationary per-axis variance σ²_c), and odometry
errors independent of them, the per-axis variance of e (pooled over x and y) is

    D(L) = 2σ²_w + 2σ²_c (1 − ρᴸ) + s · V_odo(L),

V_odo(L) the odometry's stated per-axis variance of the L-step displacement (the relative pose's
covariance composed from the accumulator's intervals) and s the odometry covariance scale, a free
parameter because the stated odometry covariance is itself often wrong. Short baselines see the white
part, long ones the correlated part; the heading (when measured) gets the same model with the wrapped
heading differences and the relative pose's heading variance. D(L) is estimated robustly per baseline
(a χ²-trimmed mean of the squared disagreements, scaled from a median first guess, so a few per cent of
gross outliers do not count), and (σ²_w, σ²_c, ρ, s) are fitted by weighted least squares over a
log-spaced set of baselines: a search over ρ with a bounded linear solve for the rest. It is covariance
adaptation in a factor graph in the sense of Watson, Gross, Taylor & Leishman, "Robust incremental state
estimation through covariance adaptation", IEEE RA-L 5(2), 2020 (who fit the measurement error model to
the estimator's residuals); here it is fitted to odometry-only differences instead, because post-fit
residuals are shrunk by the fusion itself.

Outputs: the measurements' covariance scale relative to their stated covariances (per part), ρ with its
effective-sample-size inflation (1 + ρ)/(1 − ρ), the odometry scale s and the window used.

What it cannot see: an error **constant over the window** (a bias) cancels in every difference z_{i+L} −
z_i, and the rotation fit absorbs a constant rotation; no truth-free method can see either. An error
correlated over much longer than the longest baseline looks like odometry drift (its D(L) grows
linearly, like V_odo), so ``max_odometry_scale`` bounds s and the longest baseline should exceed a few
correlation times. The scale is one number per window: heteroscedastic stated covariances are compared
through their mean per-axis variance.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize import geometry
from relocalize.errors import ConfigError, DataError
from relocalize.stats import chi2_quantile, regularized_lower_gamma
from relocalize.types import FloatArray, IntArray

TrustPart = Literal["position", "heading"]


@dataclass(frozen=True)
class TrustConfig:
    """Configuration of :func:`estimate_trust`.

    Attributes:
        max_baseline_s: longest baseline, seconds (converted to measurement steps with the median step);
            it should exceed a few correlation times of the errors it is meant to see.
        n_baselines: number of log-spaced baselines from 1 step to the longest (duplicates merged).
        rotation_window_s: length of the blocks with one fitted world ← odometry rotation each, seconds.
        max_odometry_scale: upper bound of the fitted odometry covariance scale s (lower bound 0).
        max_correlation_fraction: the correlation time searched is at most this fraction of the longest
            baseline: a longer one does not saturate within the baselines, so σ²_c is not determined
            (only σ²_c (1 − ρ) is) and its linear growth is the odometry's.
        trim_probability: χ² probability at which squared disagreements are trimmed as outliers.
        min_pairs: fewest pairs a baseline needs to be used.
    """

    max_baseline_s: float = 120.0
    n_baselines: int = 40
    rotation_window_s: float = 240.0
    max_odometry_scale: float = 100.0
    max_correlation_fraction: float = 0.25
    trim_probability: float = 0.99
    min_pairs: int = 20

    def __post_init__(self) -> None:
        for name in ("max_baseline_s", "rotation_window_s", "max_odometry_scale", "max_correlation_fraction"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ConfigError(f"trust: {name} must be a finite number > 0, got {value!r}")
        if not 0.5 < self.trim_probability <= 1.0:
            raise ConfigError(f"trust: trim_probability must be in (0.5, 1], got {self.trim_probability!r}")
        if self.n_baselines < 4 or self.min_pairs < 2:
            raise ConfigError(
                f"trust: n_baselines must be ≥ 4 and min_pairs ≥ 2, got {self.n_baselines}, {self.min_pairs}"
            )


@dataclass(frozen=True, eq=False)
class PartFit:
    """The disagreement model fitted for one part (position or heading).

    Attributes:
        part: ``"position"`` (units m, m²) or ``"heading"`` (rad, rad²).
        baseline_steps: (B,) int baselines L, measurement steps.
        disagreement: (B,) robust per-axis variance of the disagreement, D̂(L).
        odometry_variance: (B,) the odometry's stated per-axis variance of the L-step displacement.
        n_pairs: (B,) pairs behind each D̂(L).
        white_variance: σ²_w, per axis.
        correlated_variance: σ²_c, per axis (stationary variance of the AR(1) part).
        rho: ρ, AR(1) coefficient per measurement step.
        odometry_scale: s, the factor on the stated odometry covariance.
        stated_variance: mean per-axis stated variance of the measurements in the window.
    """

    part: TrustPart
    baseline_steps: IntArray
    disagreement: FloatArray
    odometry_variance: FloatArray
    n_pairs: IntArray
    white_variance: float
    correlated_variance: float
    rho: float
    odometry_scale: float
    stated_variance: float

    def model(self) -> FloatArray:
        """(B,) D(L) of the fitted model at the fitted baselines."""
        params = (self.white_variance, self.correlated_variance, self.rho, self.odometry_scale)
        return _model(self.baseline_steps, self.odometry_variance, params)

    @property
    def error_variance(self) -> float:
        """σ²_w + σ²_c: the measurements' per-axis error variance the data support."""
        return self.white_variance + self.correlated_variance

    @property
    def covariance_scale(self) -> float:
        """(σ²_w + σ²_c) / stated: the factor the stated covariance should be multiplied by."""
        return self.error_variance / self.stated_variance

    @property
    def ess_inflation(self) -> float:
        """(1 + ρ)/(1 − ρ): how many measurements count as one independent one (correlated part)."""
        return _inflation(self.rho)

    @property
    def long_run_inflation(self) -> float:
        """(σ²_w + σ²_c (1 + ρ)/(1 − ρ)) / (σ²_w + σ²_c): the variance of a long average of the errors
        relative to independent ones, white and correlated parts together (1 when σ²_c = 0)."""
        if self.error_variance <= 0.0:
            return 1.0
        correlated = self.correlated_variance * self.ess_inflation if self.correlated_variance > 0 else 0.0
        return (self.white_variance + correlated) / self.error_variance


@dataclass(frozen=True, eq=False)
class MeasurementTrust:
    """Truth-free trust in the measurements over one window.

    Attributes:
        position: the position part's fit.
        heading: the heading part's fit; None for position-only measurements.
        step_s: median measurement step, seconds (ρ is per step).
        window_utime: (first, last) µs of the measurements used.
        n_measurements: measurements in the window.
    """

    position: PartFit
    heading: PartFit | None
    step_s: float
    window_utime: tuple[int, int]
    n_measurements: int

    @property
    def position_scale(self) -> float:
        """Factor on the stated position covariance."""
        return self.position.covariance_scale

    @property
    def heading_scale(self) -> float | None:
        """Factor on the stated heading variance; None without headings."""
        return None if self.heading is None else self.heading.covariance_scale

    @property
    def rho(self) -> float:
        """ρ of the position errors, per measurement step."""
        return self.position.rho

    @property
    def ess_inflation(self) -> float:
        """(1 + ρ)/(1 − ρ) of the position errors."""
        return self.position.ess_inflation

    @property
    def correlation_time_s(self) -> float:
        """τ = −Δt / ln ρ, seconds (0 for ρ = 0, inf for ρ = 1)."""
        return _correlation_time(self.rho, self.step_s)

    @property
    def odometry_scale(self) -> float:
        """s fitted on the position part."""
        return self.position.odometry_scale


@dataclass(frozen=True, eq=False)
class OnlineTrust:
    """:func:`estimate_trust_online`'s per-frame estimates (causal: frame k uses frames before k only).

    Attributes:
        utime: (N,) µs of the frames.
        valid: (N,) bool, an estimate exists (enough earlier measurements); other rows are NaN.
        window_start: (N,) int, first measurement index of the window behind each frame (−1 if none).
        window_end: (N,) int, one past its last index (≤ the frame's own index; −1 if none).
        position_scale: (N,) factor on the stated position covariance.
        heading_scale: (N,) factor on the stated heading variance (NaN without headings).
        rho: (N,) ρ per measurement step of the position errors.
        ess_inflation: (N,) (1 + ρ)/(1 − ρ).
        odometry_scale: (N,) s.
        fits: every window's fit, in order.
        fit_index: (N,) index into ``fits`` of the fit behind each frame (−1 where none).
    """

    utime: IntArray
    valid: NDArray[np.bool_]
    window_start: IntArray
    window_end: IntArray
    position_scale: FloatArray
    heading_scale: FloatArray
    rho: FloatArray
    ess_inflation: FloatArray
    odometry_scale: FloatArray
    fits: tuple[MeasurementTrust, ...] = ()
    fit_index: IntArray | None = None


def _inflation(rho: float) -> float:
    return float("inf") if rho >= 1.0 else (1.0 + rho) / (1.0 - rho)


def _correlation_time(rho: float, step_s: float) -> float:
    if rho <= 0.0:
        return 0.0
    return float("inf") if rho >= 1.0 else -step_s / float(np.log(rho))


def _model(steps: IntArray, v_odo: FloatArray, params: tuple[float, float, float, float]) -> FloatArray:
    white, corr, rho, scale = params
    lags = np.asarray(steps, dtype=np.float64)
    return np.asarray(2.0 * white + 2.0 * corr * (1.0 - rho**lags) + scale * v_odo)


def _check_inputs(
    utime: IntArray,
    position: FloatArray,
    covariance: FloatArray,
    heading: FloatArray | None,
    odometry_delta: FloatArray,
    odometry_covariance: FloatArray,
) -> None:
    n = utime.shape[0]
    if utime.ndim != 1 or n < 3:
        raise DataError(
            f"trust: utime must be a 1-D array of at least 3 measurement times, got {utime.shape}"
        )
    if np.any(np.diff(utime) <= 0):
        i = int(np.flatnonzero(np.diff(utime) <= 0)[0]) + 1
        raise DataError(f"trust: utime must be strictly increasing; measurement {i} is {int(utime[i])} µs")
    wanted: list[tuple[str, FloatArray | None, list[tuple[int, ...]]]] = [
        ("position", position, [(n, 2)]),
        ("covariance", covariance, [(n, 2, 2), (n, 3, 3)]),
        ("heading", heading, [(n,)]),
        ("odometry_delta", odometry_delta, [(n - 1, 3)]),
        ("odometry_covariance", odometry_covariance, [(n - 1, 3, 3)]),
    ]
    if heading is not None and covariance.shape[1:] != (3, 3):
        raise DataError(f"trust: headings need (N, 3, 3) covariances, got {covariance.shape}")
    for name, values, want in wanted:
        if values is None:
            continue
        if values.shape not in want:
            raise DataError(
                f"trust: {name} must have shape {' or '.join(map(str, want))}, got {values.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1))
        if bad.size:
            raise DataError(f"trust: {name} row {int(bad[0])} is not finite")


def _integrate(delta: FloatArray) -> FloatArray:
    """(N, 3) poses o_k of the window's odometry in its own frame (o_0 = identity), heading unwrapped."""
    theta = np.concatenate([[0.0], np.cumsum(delta[:, 2])])
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    step = np.stack([c * delta[:, 0] - s * delta[:, 1], s * delta[:, 0] + c * delta[:, 1]], axis=1)
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)], axis=0)
    return np.column_stack([xy, theta])


def _cumulative_covariance(odo: FloatArray, cov: FloatArray) -> FloatArray:
    """(N, 3, 3) C_k = Σ_{m ≤ k} Ad(o_m) Q_{m−1} Ad(o_m)ᵀ (C_0 = 0), so that the relative pose i → j has
    covariance Ad(o_j⁻¹)(C_j − C_i)Ad(o_j⁻¹)ᵀ on its end axes (first-order composition)."""
    ad = geometry.adjoint(odo[1:])
    terms = np.einsum("kab,kbc,kdc->kad", ad, cov, ad)
    return np.concatenate([np.zeros((1, 3, 3)), np.cumsum(terms, axis=0)], axis=0)


def _block_rotations(utime: IntArray, position: FloatArray, odo: FloatArray, block_s: float) -> FloatArray:
    """(N,) angle of the world ← odometry rotation of each measurement's block (2-D Procrustes)."""
    block = ((utime - utime[0]) // round(block_s * 1e6)).astype(np.int64)
    angle = np.zeros(utime.shape[0])
    for b in np.unique(block):
        sel = block == b
        z = position[sel] - position[sel].mean(axis=0)
        o = odo[sel, :2] - odo[sel, :2].mean(axis=0)
        cross = float(np.sum(o[:, 0] * z[:, 1] - o[:, 1] * z[:, 0]))
        dot = float(np.sum(o[:, 0] * z[:, 0] + o[:, 1] * z[:, 1]))
        angle[sel] = np.arctan2(cross, dot)
    # A short last block (few points) borrows its predecessor's rotation.
    last = block == block[-1]
    if block[-1] > 0 and int(last.sum()) < 10:
        angle[last] = angle[np.flatnonzero(~last)[-1]]
    return angle


def _robust_variance(squared: FloatArray, dof: int, trim_probability: float) -> float:
    """Per-axis variance from squared norms of dof-dimensional disagreements: a χ²-trimmed mean scaled
    from a median first guess (so gross outliers do not count), corrected for the trimming."""
    first = float(np.median(squared)) / chi2_quantile(0.5, dof)
    if first <= 0.0:
        return 0.0
    if trim_probability >= 1.0:
        return float(np.mean(squared)) / dof
    q = chi2_quantile(trim_probability, dof)
    kept = squared[squared <= q * first]
    truncated_mean = dof * regularized_lower_gamma((dof + 2) / 2.0, q / 2.0) / trim_probability
    return float(np.mean(kept)) / truncated_mean


def _baselines(n: int, step_s: float, config: TrustConfig) -> IntArray:
    longest = int(np.clip(round(config.max_baseline_s / step_s), 4, n - config.min_pairs))
    if longest < 4:
        raise DataError(f"trust: {n} measurements are too few for baselines (need ≥ {config.min_pairs + 4})")
    return np.unique(np.round(np.geomspace(1, longest, config.n_baselines)).astype(np.int64))


def _box_lstsq(design: FloatArray, target: FloatArray, upper: FloatArray) -> tuple[float, FloatArray]:
    """min ‖design x − target‖² subject to 0 ≤ x ≤ upper, for a few columns: the unconstrained solution
    when feasible, else the best feasible one over every choice of free, lower-bound and upper-bound
    columns (exact for a convex box-constrained problem; 3ᵏ small solves)."""
    x = np.asarray(np.linalg.lstsq(design, target, rcond=None)[0], dtype=np.float64)
    if np.all(x >= 0.0) and np.all(x <= upper):
        return float(np.sum((design @ x - target) ** 2)), x
    best_cost, best_x = np.inf, np.zeros(design.shape[1])
    for states in itertools.product((0, 1, 2), repeat=design.shape[1]):  # free, at 0, at upper
        fixed = np.array([0.0 if st != 2 else upper[j] for j, st in enumerate(states)])
        free = np.array([st == 0 for st in states])
        if np.any(~free & ~np.isfinite(fixed)):
            continue
        trial = np.where(free, 0.0, fixed)
        if free.any():
            rest = target - design[:, ~free] @ trial[~free]
            trial[free], *_ = np.linalg.lstsq(design[:, free], rest, rcond=None)
        if np.all(trial >= -1e-15) and np.all(trial <= upper):
            cost = float(np.sum((design @ trial - target) ** 2))
            if cost < best_cost:
                best_cost, best_x = cost, np.clip(trial, 0.0, upper)
    return best_cost, best_x


def _fit(steps: IntArray, d_hat: FloatArray, v_odo: FloatArray, config: TrustConfig) -> tuple[float, ...]:
    """(σ²_w, σ²_c, ρ, s) minimizing the relative squared misfit of D(L): a search over the correlation
    time in steps (log grid, then a bounded refinement) with a bounded linear solve for the rest; the
    weights are 1/D̂ on the first pass and 1/D_model on the second."""
    lags = steps.astype(np.float64)
    floor = max(float(np.max(d_hat)) * 1e-9, 1e-300)
    upper = np.array([np.inf, np.inf, config.max_odometry_scale])

    from scipy import optimize  # only when fitting: the replay's start-up does not pay for it

    def solve(log_tau: float, weight: FloatArray) -> tuple[float, FloatArray]:
        rho = float(np.exp(-1.0 / np.exp(log_tau)))
        design = np.column_stack([2.0 * np.ones_like(lags), 2.0 * (1.0 - rho**lags), v_odo]) * weight[:, None]
        return _box_lstsq(design, d_hat * weight, upper)

    weight = 1.0 / np.maximum(d_hat, floor)
    grid = np.linspace(np.log(0.05), np.log(config.max_correlation_fraction * lags[-1]), 120)
    x, rho = np.zeros(3), 0.0
    for _ in range(2):
        w = weight
        costs = [solve(g, w)[0] for g in grid]
        best = int(np.argmin(costs))
        lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
        res = optimize.minimize_scalar(lambda g, w=w: solve(g, w)[0], bounds=(lo, hi), method="bounded")
        log_tau = float(res.x) if res.fun <= costs[best] else float(grid[best])
        x = solve(log_tau, w)[1]
        rho = float(np.exp(-1.0 / np.exp(log_tau)))
        model = _model(steps, v_odo, (float(x[0]), float(x[1]), rho, float(x[2])))
        weight = 1.0 / np.maximum(model, floor)
    white, correlated = float(x[0]), float(x[1])
    if rho < 0.05 or correlated <= 1e-12 * max(white, floor):
        # A part that decorrelates within a step is white (the two columns are then the same).
        white, correlated, rho = white + correlated, 0.0, 0.0
    return white, correlated, rho, float(x[2])


def _part_fit(
    part: TrustPart,
    steps: IntArray,
    disagreement_of: Callable[[int], tuple[float, float, int]],
    stated_variance: float,
    config: TrustConfig,
) -> PartFit:
    rows = [disagreement_of(int(lag)) for lag in steps]
    d_hat = np.array([r[0] for r in rows])
    v_odo = np.array([r[1] for r in rows])
    n_pairs = np.array([r[2] for r in rows], dtype=np.int64)
    white, corr, rho, scale = _fit(steps, d_hat, v_odo, config)
    return PartFit(part, steps, d_hat, v_odo, n_pairs, white, corr, rho, scale, stated_variance)


def estimate_trust(
    utime: IntArray,
    position: FloatArray,
    covariance: FloatArray,
    odometry_delta: FloatArray,
    odometry_covariance: FloatArray,
    *,
    heading: FloatArray | None = None,
    config: TrustConfig | None = None,
) -> MeasurementTrust:
    """Fit the disagreement model to one window of measurements and the odometry between them.

    Args:
        utime: (N,) int64 µs measurement times, strictly increasing.
        position: (N, 2) measured positions, metres, world axes.
        covariance: (N, 2, 2) or (N, 3, 3) stated measurement covariances, world axes (x, y[, θ]).
        odometry_delta: (N − 1, 3) odometry relative poses between consecutive measurement times,
            start_T_end (x, y, θ), as ``RelativePoses.delta`` from ``relocalize.odometry.accumulate``.
        odometry_covariance: (N − 1, 3, 3) their covariances on the end pose's axes
            (``RelativePoses.covariance``).
        heading: (N,) measured headings, radians; None for position-only measurements.
        config: baselines, rotation blocks and bounds; defaults to ``TrustConfig()``.

    Returns:
        The fit per part with the covariance scales, ρ, (1 + ρ)/(1 − ρ) and the odometry scale.

    Raises:
        DataError: wrong shapes, non-finite rows, times not increasing, too few measurements.
    """
    cfg = config if config is not None else TrustConfig()
    t = np.asarray(utime)
    z, cov = np.asarray(position, dtype=np.float64), np.asarray(covariance, dtype=np.float64)
    delta, qcov = np.asarray(odometry_delta, np.float64), np.asarray(odometry_covariance, np.float64)
    h = None if heading is None else np.asarray(heading, dtype=np.float64)
    _check_inputs(t, z, cov, h, delta, qcov)
    step_s = float(np.median(np.diff(t))) * 1e-6
    steps = _baselines(t.shape[0], step_s, cfg)
    odo = _integrate(delta)
    c_cum = _cumulative_covariance(odo, qcov)
    angle = _block_rotations(t, z, odo, cfg.rotation_window_s)
    rel_cov: dict[int, FloatArray] = {}

    def relative_covariance(lag: int) -> FloatArray:
        if lag not in rel_cov:
            ad = geometry.adjoint(geometry.inverse(odo[lag:]))
            rel_cov[lag] = np.einsum("kab,kbc,kdc->kad", ad, c_cum[lag:] - c_cum[:-lag], ad)
        return rel_cov[lag]

    def position_disagreement(lag: int) -> tuple[float, float, int]:
        d_odo = odo[lag:, :2] - odo[:-lag, :2]
        c, s = np.cos(angle[:-lag]), np.sin(angle[:-lag])
        rotated = np.stack([c * d_odo[:, 0] - s * d_odo[:, 1], s * d_odo[:, 0] + c * d_odo[:, 1]], axis=1)
        e = (z[lag:] - z[:-lag]) - rotated
        v = relative_covariance(lag)
        var = _robust_variance(np.sum(e**2, axis=1), 2, cfg.trim_probability)
        return var, float(np.mean(v[:, 0, 0] + v[:, 1, 1])) / 2.0, e.shape[0]

    stated_pos = float(np.mean(cov[:, 0, 0] + cov[:, 1, 1])) / 2.0
    pos_fit = _part_fit("position", steps, position_disagreement, stated_pos, cfg)
    head_fit = None
    if h is not None:
        hh = h

        def heading_disagreement(lag: int) -> tuple[float, float, int]:
            e = geometry.wrap_angle((hh[lag:] - hh[:-lag]) - (odo[lag:, 2] - odo[:-lag, 2]))
            var = _robust_variance(e**2, 1, cfg.trim_probability)
            return var, float(np.mean(relative_covariance(lag)[:, 2, 2])), e.shape[0]

        head_fit = _part_fit("heading", steps, heading_disagreement, float(np.mean(cov[:, 2, 2])), cfg)
    return MeasurementTrust(pos_fit, head_fit, step_s, (int(t[0]), int(t[-1])), int(t.shape[0]))


def estimate_trust_online(
    utime: IntArray,
    position: FloatArray,
    covariance: FloatArray,
    odometry_delta: FloatArray,
    odometry_covariance: FloatArray,
    *,
    heading: FloatArray | None = None,
    window: int = 3000,
    min_window: int = 300,
    update_every: int = 100,
    config: TrustConfig | None = None,
) -> OnlineTrust:
    """The same fit over the last ``window`` measurements before each frame: causal, truth-free.

    The fit is redone every ``update_every`` frames; frame k gets the latest fit whose window ends at or
    before k (measurements k−W … k−1 at most, never frame k's own), and NaN (``valid`` False) until
    ``min_window`` measurements precede it.

    Args:
        utime, position, covariance, odometry_delta, odometry_covariance, heading: as
            :func:`estimate_trust`, for the whole session.
        window: W, most measurements in a window.
        min_window: fewest measurements for a first estimate.
        update_every: frames between refits.
        config: as :func:`estimate_trust`.

    Returns:
        One row per measurement frame.
    """
    if not 3 <= min_window <= window or update_every < 1:
        raise ConfigError(
            f"trust: need 3 ≤ min_window ≤ window and update_every ≥ 1, got {min_window}, {window}, "
            f"{update_every}"
        )
    t = np.asarray(utime)
    n = t.shape[0]
    out = {name: np.full(n, np.nan) for name in ("pos", "head", "rho", "infl", "odo")}
    start, end = np.full(n, -1, np.int64), np.full(n, -1, np.int64)
    fits: list[MeasurementTrust] = []
    index = np.full(n, -1, np.int64)
    for stop in range(min_window, n, update_every):
        first = max(0, stop - window)
        fit = estimate_trust(
            t[first:stop],
            np.asarray(position)[first:stop],
            np.asarray(covariance)[first:stop],
            np.asarray(odometry_delta)[first : stop - 1],
            np.asarray(odometry_covariance)[first : stop - 1],
            heading=None if heading is None else np.asarray(heading)[first:stop],
            config=config,
        )
        rows = slice(stop, min(stop + update_every, n))
        out["pos"][rows], out["rho"][rows] = fit.position_scale, fit.rho
        out["infl"][rows], out["odo"][rows] = fit.ess_inflation, fit.odometry_scale
        out["head"][rows] = np.nan if fit.heading_scale is None else fit.heading_scale
        start[rows], end[rows] = first, stop
        index[rows] = len(fits)
        fits.append(fit)
    return OnlineTrust(
        t.copy(),
        end >= 0,
        start,
        end,
        out["pos"],
        out["head"],
        out["rho"],
        out["infl"],
        out["odo"],
        tuple(fits),
        index,
    )
