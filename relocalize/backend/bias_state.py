"""Whole-log fusion with an explicit Gauss–Markov measurement-bias state: the exact model behind the
truth-free trust estimate (relocalize.evaluation.trust), to compare its approximations against.

The measurement errors are white plus a first-order Gauss–Markov (AR(1), per measurement step) part, per
world axis, as trust's fit models them:

    z_k = t(X_k) + b_k + w_k,   w_k ~ N(0, σ²_w I),
    b_{k+1} = ρ b_k + u_k,      u_k ~ N(0, (1 − ρ²) σ²_c I),   b_0 ~ N(0, σ²_c I) (stationary),

X_k the pose (``gtsam.Pose2``, key ``X(k)``), b_k the position bias (``gtsam.Point2``, key ``B(k)``, m, world
axes) of frame k. Factors: a prior on X(0); odometry ``BetweenFactorPose2`` (covariance on the end pose's
axes); the bias chain (``gtsam.JacobianFactor`` in a ``gtsam.LinearContainerFactor``: linear, so exact for
any b) and the stationary prior on b_0; per frame a measurement factor on (X(k), B(k)) with the
world-axes residual

    r_k = [t(X_k) + b_k − z_xy ; wrap(θ(X_k) − z_θ)],   ∂r/∂ξ = [R(θ) 0 ; 0 0 1],  ∂r/∂b = [I ; 0]

(ξ a right perturbation, X ∘ Exp(ξ)). Levenberg–Marquardt (``gtsam.LevenbergMarquardtOptimizer``) solves
the whole log in rounds: each measurement factor enters linearized at the previous round's solution (a
``LinearContainerFactor``) until no pose or bias moves by more than ``tolerance``; at that fixed point the
linearized factors have the true ones' values and gradients, so it is the exact solution, and R(θ) is the
only nonlinearity, so a few rounds do. Not a ``gtsam.CustomFactor``: in the gtsam 4.3 wheel its Python
callback gets a copy of the optimizer's whole ``Values`` on every call, which makes a whole-log solve
O(N²) (14 s for 3,000 frames).

**Heading.** Only the position carries the bias. A measured heading keeps its stated (θθ) variance,
white; the stated position block and its cross terms with the heading are replaced by the model (σ²_w I).
Position-only measurements ((N, 2) positions) have no heading row.

:func:`fuse_independent` is the same graph without the bias, each measurement independent with its full
stated world-axes covariance (the back end's assumption): the baseline, and with a scaled covariance the
trust "inflate" approximation. σ²_c = 0 makes :func:`fuse_with_bias_state` that graph (no bias variables).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, X
from numpy.typing import NDArray

from relocalize import geometry
from relocalize.backend import factors, scalar
from relocalize.errors import DataError, SolverError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Eigenvalue floor of every covariance made into a noise model (units²).
MIN_VARIANCE = 1e-12


@dataclass(frozen=True, eq=False)
class BiasStateResult:
    """The smoothed whole-log solution.

    Attributes:
        utime: (N,) µs of the measurement frames.
        pose: (N, 3) smoothed world_T_body (x, y, θ), metres and radians.
        bias: (N, 2) smoothed position bias b_k, metres, world axes (zeros without a bias state).
        position_covariance: (N, 2, 2) marginal covariance of each position, m², world axes (or None).
        has_bias_state: the graph had bias variables (σ²_c > 0).
        rounds: relinearization rounds; iterations: Levenberg–Marquardt iterations over all rounds.
        final_error: ½ Σ ‖whitened residual‖² at the solution.
    """

    utime: IntArray
    pose: FloatArray
    bias: FloatArray
    position_covariance: FloatArray | None
    has_bias_state: bool
    rounds: int
    iterations: int
    final_error: float


def measurement_residual(pose: FloatArray, bias: FloatArray, measurement: FloatArray) -> FloatArray:
    """(N, d) world-axes residuals r = [t + b − z_xy ; wrap(θ − z_θ)] of (N, 3) poses, (N, 2) biases and
    (N, d) measurements (d = 3 poses, d = 2 positions)."""
    r = pose[:, :2] + bias - measurement[:, :2]
    if measurement.shape[1] == 2:
        return np.asarray(r)
    return np.column_stack([r, geometry.wrap_angle(pose[:, 2] - measurement[:, 2])])


def measurement_jacobian(pose: FloatArray, dim: int) -> FloatArray:
    """(N, d, 3) ∂r/∂ξ of :func:`measurement_residual` for a right perturbation pose ∘ Exp(ξ); ∂r/∂b is
    the constant [I ; 0]."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    h = np.zeros((pose.shape[0], dim, 3))
    h[:, 0, 0], h[:, 0, 1], h[:, 1, 0], h[:, 1, 1] = c, -s, s, c
    if dim == 3:
        h[:, 2, 2] = 1.0
    return h


def _check_shapes(utime: IntArray, arrays: dict[str, FloatArray]) -> None:
    n = utime.shape[0]
    if utime.ndim != 1 or n < 2:
        raise DataError(f"bias state: utime must be a 1-D array of at least 2 frame times, got {utime.shape}")
    if np.any(np.diff(utime) <= 0):
        i = int(np.flatnonzero(np.diff(utime) <= 0)[0]) + 1
        raise DataError(f"bias state: utime must be strictly increasing; frame {i} is {int(utime[i])} µs")
    z = arrays["measurement_pose"]
    d = z.shape[1] if z.ndim == 2 and z.shape[1] in (2, 3) else 3
    wanted = {"measurement_pose": (n, d), "measurement_cov": (n, d, d), "odometry_delta": (n - 1, 3)}
    wanted |= {"odometry_cov": (n - 1, 3, 3), "prior_pose": (3,), "prior_cov": (3, 3)}
    for name, want in wanted.items():
        values = arrays[name]
        if values.shape != want:
            extra = " ((N, 3) poses or (N, 2) positions)" if name == "measurement_pose" else ""
            raise DataError(f"bias state: {name} must have shape {want}{extra}, got {values.shape}")
        bad = np.flatnonzero(~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1))
        if bad.size:
            where = f"row {int(bad[0])}" if values.ndim > 1 else "value"
            raise DataError(f"bias state: {name} {where} is not finite: {values[int(bad[0])].tolist()}")


def _check_model(white_variance: float, correlated_variance: float, rho: float) -> None:
    for name, value, ok, want in (
        ("white_variance", white_variance, white_variance > 0.0, "a finite number > 0 (m²)"),
        ("correlated_variance", correlated_variance, correlated_variance >= 0.0, "a finite number ≥ 0 (m²)"),
        ("rho", rho, -1.0 < rho < 1.0, "in (−1, 1) (per measurement step)"),
    ):
        if not (math.isfinite(value) and ok):
            raise DataError(f"bias state: {name} must be {want}, got {value!r}")


def _whiteners(covariance: FloatArray) -> FloatArray:
    """(N, d, d) L with L Σ Lᵀ = I, after each Σ is checked (DataError naming the frame)."""
    check = factors.checked_covariance
    checked = [check(c, "measurement", min_variance=MIN_VARIANCE, frame=k) for k, c in enumerate(covariance)]
    return np.asarray(np.linalg.inv(np.linalg.cholesky(np.array(checked))))


def _prior_and_odometry(
    delta: FloatArray, odo_cov: FloatArray, prior_pose: FloatArray, prior_cov: FloatArray
) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    prior = factors.checked_covariance(prior_cov, "initial prior", min_variance=MIN_VARIANCE, frame=0)
    graph.add(factors.pose_prior_factor(X(0), prior_pose, prior, None))
    for k in range(delta.shape[0]):
        cov = factors.checked_covariance(odo_cov[k], "odometry", min_variance=MIN_VARIANCE, frame=k + 1)
        graph.add(factors.between_factor(X(k), X(k + 1), delta[k], cov))
    return graph


def _add_bias_chain(graph: gtsam.NonlinearFactorGraph, n: int, variance: float, rho: float) -> None:
    """b_0 ~ N(0, σ²_c I) and b_{k+1} − ρ b_k ~ N(0, (1 − ρ²) σ²_c I), exactly linear."""
    zero, eye, variance = np.zeros(2), np.eye(2), max(variance, MIN_VARIANCE)
    graph.add(gtsam.PriorFactorPoint2(B(0), zero, gtsam.noiseModel.Isotropic.Sigma(2, math.sqrt(variance))))
    shock = gtsam.noiseModel.Isotropic.Sigma(2, math.sqrt(max((1.0 - rho**2) * variance, MIN_VARIANCE)))
    for k in range(n - 1):
        at_zero = gtsam.Values()
        at_zero.insert(B(k), zero)
        at_zero.insert(B(k + 1), zero)
        chain = gtsam.JacobianFactor(B(k), -rho * eye, B(k + 1), eye, zero, shock)
        graph.add(gtsam.LinearContainerFactor(chain, at_zero))


@dataclass(frozen=True)
class _Graph:
    """The factors that stay (prior, odometry, bias chain), the measurements and their whiteners."""

    fixed: gtsam.NonlinearFactorGraph
    z: FloatArray
    whitener: FloatArray

    def at(
        self, pose: FloatArray, bias: FloatArray | None
    ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The whole graph with each measurement factor linearized at (pose, bias) — whitened A = L ∂r and
        b = −L r, so that A δ − b = L r to first order — and (pose, bias) as values."""
        graph, values = gtsam.NonlinearFactorGraph(self.fixed), gtsam.Values()
        (n, dim), w = self.z.shape, self.whitener
        r = np.einsum(
            "kab,kb->ka", w, measurement_residual(pose, np.zeros((n, 2)) if bias is None else bias, self.z)
        )
        a_pose, a_bias = np.einsum("kab,kbc->kac", w, measurement_jacobian(pose, dim)), w @ np.eye(dim, 2)
        unit = gtsam.noiseModel.Unit.Create(dim)
        for k in range(n):
            at = gtsam.Values()
            at.insert(X(k), factors.pose2(pose[k]))
            if bias is None:
                linear = gtsam.JacobianFactor(X(k), a_pose[k], -r[k], unit)
            else:
                at.insert(B(k), bias[k])
                linear = gtsam.JacobianFactor(X(k), a_pose[k], B(k), a_bias[k], -r[k], unit)
            graph.add(gtsam.LinearContainerFactor(linear, at))
            values.insert(at)
        return graph, values


def _solve(
    g: _Graph, pose: FloatArray, bias: FloatArray | None, options: tuple[bool, int, float]
) -> tuple[FloatArray, FloatArray | None, FloatArray | None, tuple[int, int, float]]:
    """Rounds of LM from (pose, bias: None without a bias state), the measurements relinearized each
    round; ``options`` (marginals, max rounds, tolerance).
    Returns poses, biases, position marginals (world axes) and (rounds, iterations, final error)."""
    marginals, max_rounds, tolerance = options
    n = g.z.shape[0]
    params = gtsam.LevenbergMarquardtParams()
    # A few iterations per round: the rounds, not one round's tolerance, decide convergence (a round run
    # to a tight tolerance spends most of its time raising λ against round-off).
    params.setMaxIterations(5)
    params.setRelativeErrorTol(1e-6)
    iterations, moved = 0, math.inf
    for rounds in range(1, max_rounds + 1):
        graph, start = g.at(pose, bias)
        try:
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, start, params)
            values = optimizer.optimize()
        except RuntimeError as e:
            raise SolverError(f"bias-state smoothing of {n} frames failed in round {rounds}: {e}") from None
        iterations += int(optimizer.iterations())
        new_pose = np.array([factors.pose_array(values.atPose2(X(k))) for k in range(n)])
        moved = float(np.max(np.abs(geometry.local_coordinates(pose, new_pose))))
        if bias is not None:
            new_bias = np.array([values.atPoint2(B(k)) for k in range(n)])
            moved, bias = max(moved, float(np.max(np.abs(new_bias - bias)))), new_bias
        pose = new_pose
        if moved <= tolerance:
            break
    if moved > tolerance:
        raise SolverError(
            f"bias-state smoothing of {n} frames: still moving {moved:.3g} after {max_rounds} rounds"
        )
    graph = g.at(pose, bias)[0]
    position_cov = None
    if marginals:
        m, rotate = gtsam.Marginals(graph, values), scalar.covariance_body_to_world
        position_cov = np.array([rotate(m.marginalCovariance(X(k)), pose[k, 2])[:2, :2] for k in range(n)])
    return pose, bias, position_cov, (rounds, iterations, float(graph.error(values)))


#: The array arguments after utime, in order.
_NAMES = ("measurement_pose", "measurement_cov", "odometry_delta", "odometry_cov", "prior_pose", "prior_cov")


def _fuse(
    utime: IntArray,
    arrays: tuple[FloatArray, ...],
    model_cov: FloatArray | None,
    bias_model: tuple[float, float] | None,
    initial_pose: FloatArray | None,
    options: tuple[bool, int, float],
) -> BiasStateResult:
    """Checks, graph and solve; ``model_cov`` (N, d, d) replaces the stated covariances when given;
    ``bias_model`` (σ²_c > 0, ρ) adds the bias state."""
    if options[1] < 1 or not (math.isfinite(options[2]) and options[2] > 0.0):
        raise DataError(f"bias state: need max_rounds ≥ 1 and tolerance > 0, got {options[1]}, {options[2]}")
    t = np.asarray(utime)
    if t.dtype.kind not in "iu":
        raise DataError(f"bias state: utime must be integer microseconds, got dtype {t.dtype}")
    a = {name: np.asarray(v, dtype=np.float64) for name, v in zip(_NAMES, arrays, strict=True)}
    _check_shapes(t, a)
    z, n = a["measurement_pose"], t.shape[0]
    whitener = _whiteners(a["measurement_cov"] if model_cov is None else model_cov)
    fixed = _prior_and_odometry(a["odometry_delta"], a["odometry_cov"], a["prior_pose"], a["prior_cov"])
    if bias_model is not None:
        _add_bias_chain(fixed, n, *bias_model)
    if initial_pose is not None:
        start = np.asarray(initial_pose, dtype=np.float64)
        if start.shape != (n, 3) or not np.all(np.isfinite(start)):
            raise DataError(f"bias state: initial_pose must be a finite ({n}, 3) array, got {start.shape}")
    elif z.shape[1] == 3:
        start = z.copy()
    else:  # position-only: the measured positions, heading from the prior's plus odometry's increments
        heading = a["prior_pose"][2] + np.concatenate([[0.0], np.cumsum(a["odometry_delta"][:, 2])])
        start = np.column_stack([z, geometry.wrap_angle(heading)])
    bias0 = None if bias_model is None else np.zeros((n, 2))
    pose, bias, cov, (rounds, iterations, error) = _solve(_Graph(fixed, z, whitener), start, bias0, options)
    out = np.zeros((n, 2)) if bias is None else bias
    return BiasStateResult(t.astype(np.int64), pose, out, cov, bias is not None, rounds, iterations, error)


def fuse_with_bias_state(
    utime: IntArray,
    measurement_pose: FloatArray,
    measurement_cov: FloatArray,
    odometry_delta: FloatArray,
    odometry_cov: FloatArray,
    *,
    white_variance: float,
    correlated_variance: float,
    rho: float,
    prior_pose: FloatArray,
    prior_cov: FloatArray,
    initial_pose: FloatArray | None = None,
    marginals: bool = False,
    max_rounds: int = 20,
    tolerance: float = 1e-8,
) -> BiasStateResult:
    """Smooth the whole log with the white + AR(1) measurement-error model (module docstring).

    Args:
        utime: (N,) int64 µs of the measurement frames, strictly increasing.
        measurement_pose: (N, 3) measured poses (x, y, θ) or (N, 2) positions, metres/radians, world axes.
        measurement_cov: (N, 3, 3) or (N, 2, 2) stated covariances, world axes; only the θθ entry is used
            (the heading's white variance): the position's model is the next three arguments.
        odometry_delta: (N − 1, 3) relative poses start_T_end between consecutive frames.
        odometry_cov: (N − 1, 3, 3) their covariances on the end pose's axes.
        white_variance: σ²_w > 0, per-axis variance of the white position error, m².
        correlated_variance: σ²_c ≥ 0, stationary per-axis variance of the AR(1) bias, m² (0: no bias).
        rho: ρ in (−1, 1), the bias's AR(1) coefficient per measurement step.
        prior_pose: (3,) prior on X(0), world_T_body; prior_cov: (3, 3) its covariance, world axes.
        initial_pose: (N, 3) first linearization point; default the measured poses (position-only: the
            measured positions, heading from the prior's plus the odometry's increments).
        marginals: also compute each pose's marginal position covariance (``gtsam.Marginals``).
        max_rounds: relinearization rounds at most; tolerance: the largest change (m, rad) that ends them.

    Raises:
        DataError: wrong shapes, non-finite values, times not increasing, a bad model parameter or a
            covariance that is not symmetric positive semi-definite.
        SolverError: GTSAM failed, or the rounds did not settle.
    """
    _check_model(float(white_variance), float(correlated_variance), float(rho))
    cov = np.asarray(measurement_cov, dtype=np.float64)
    dim = cov.shape[1] if cov.ndim == 3 and cov.shape[1:] in ((2, 2), (3, 3)) else 0
    model = np.zeros((cov.shape[0] if dim else 0, dim, dim))
    if dim:
        model[:, 0, 0] = model[:, 1, 1] = white_variance
        model[:, 2:, 2:] = cov[:, 2:, 2:]  # the heading's stated variance (none for positions)
    arrays = (measurement_pose, cov, odometry_delta, odometry_cov, prior_pose, prior_cov)
    bias_model = (float(correlated_variance), float(rho)) if correlated_variance > 0.0 else None
    return _fuse(utime, arrays, model, bias_model, initial_pose, (marginals, max_rounds, tolerance))


def fuse_independent(
    utime: IntArray,
    measurement_pose: FloatArray,
    measurement_cov: FloatArray,
    odometry_delta: FloatArray,
    odometry_cov: FloatArray,
    *,
    prior_pose: FloatArray,
    prior_cov: FloatArray,
    initial_pose: FloatArray | None = None,
    marginals: bool = False,
    max_rounds: int = 20,
    tolerance: float = 1e-8,
) -> BiasStateResult:
    """The same batch graph without a bias state: each measurement independent, with its full stated
    world-axes covariance (cross terms included). Arguments as :func:`fuse_with_bias_state`."""
    arrays = (measurement_pose, measurement_cov, odometry_delta, odometry_cov, prior_pose, prior_cov)
    return _fuse(utime, arrays, None, None, initial_pose, (marginals, max_rounds, tolerance))
