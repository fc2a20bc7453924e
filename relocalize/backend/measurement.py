"""How the back end treats one measurement: its innovation against a predicted pose, the χ² gate, the
robust kernel, and the factors a frame brings (odometry link plus the measurement when it passes).

A measurement is a full pose (x, y, θ) with a world-axes covariance, or position-only (θ NaN, only the 2×2
block read). Its innovation is computed against the predicted pose (covariance on the pose's own axes,
rotated to world axes here); the squared Mahalanobis distance is the NIS, with the measurement's own
dimension (3 or 2), and the gate rejects it above the χ² quantile ``gate_probability``. Conventions:
docs/backend.md ("Measurement handling").

A measurement with weighted modes (:class:`~relocalize.backend.kidnap.FrameModes`) becomes one
max-mixture (:class:`~relocalize.backend.factors.MaxMixture`) instead — the chosen mode's compiled
factor, re-chosen from the estimate (:mod:`~relocalize.backend.mixtures`), or with
``mixture_factor = "custom"`` one Python factor —: the gate is then its null component (at the same χ²
quantile, judged on the chosen mode at the estimate, not before the update), and the kernel, the
down-weighting and the status are those of the mode chosen at the estimate.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.barron import BARRON_KERNELS, kernel_for
from relocalize.backend.factors import (
    MaxMixture,
    between_factor,
    checked_covariance,
    checked_pose,
    kernel_weight,
    make_kernel,
    max_mixture_factor,
    pose_prior_factor,
    position_prior_factor,
)
from relocalize.backend.kidnap import FrameModes
from relocalize.backend.mixtures import MixtureTerm, TermGraph
from relocalize.backend.strategies import BackendConfig
from relocalize.errors import ConfigError, DataError
from relocalize.stats import chi2_quantile

FloatArray = NDArray[np.float64]


def _innovation(
    pred: FloatArray, pred_cov_world: FloatArray, m: FloatArray, m_cov: FloatArray
) -> tuple[float, FloatArray, int]:
    """(NIS, innovation covariance S, dimension) of a measurement against a predicted pose and its
    world-axes covariance (position only when the measurement's θ is NaN)."""
    if math.isfinite(m[2]):
        nu = np.array([m[0] - pred[0], m[1] - pred[1], scalar.wrap(m[2] - pred[2])])
        s = pred_cov_world + m_cov
        dim = 3
    else:
        nu = m[:2] - pred[:2]
        s = pred_cov_world[:2, :2] + m_cov[:2, :2]
        dim = 2
    return scalar.mahalanobis2(nu, s), s, dim


def checked_modes(
    modes: FrameModes, measurement: FloatArray, *, min_variance: float, frame: int, utime: int
) -> FrameModes:
    """A measurement's modes with checked covariances (:func:`checked_covariance`; the 2×2 block of a
    position-only mode, the rest NaN), each of the measurement's kind (full pose or position-only).

    Raises:
        DataError: mismatched lengths, a non-finite position, a mode of the other kind, a weight outside
            (0, 1], or a covariance that is not PSD, naming the frame, utime and mode.
    """
    pose = np.asarray(modes.pose, dtype=np.float64).reshape(-1, 3)
    weight = np.asarray(modes.weight, dtype=np.float64).reshape(-1)
    cov = np.asarray(modes.covariance, dtype=np.float64).reshape(-1, 3, 3)
    where = f" at frame {frame}, utime {utime}"
    if not 1 <= len(weight) == len(pose) == len(cov):
        raise DataError(f"measurement modes{where}: need one pose, covariance and weight each")
    full = bool(np.isfinite(measurement[2]))
    out = np.full_like(cov, np.nan)
    for i in range(len(weight)):
        what = f"mode {i} of the measurement"
        checked_pose(pose[i, :2], f"{what}'s position", frame=frame, utime=utime)
        if bool(np.isfinite(pose[i, 2])) != full:
            kind = "a full pose" if full else "position-only"
            raise DataError(f"{what}{where} is not {kind}, as the measurement is")
        if not 0.0 < weight[i] <= 1.0:
            raise DataError(f"{what}{where} has weight {weight[i]!r}, not in (0, 1]")
        block = slice(0, 3) if full else slice(0, 2)
        out[i, block, block] = checked_covariance(
            cov[i, block, block], what, min_variance=min_variance, frame=frame, utime=utime
        )
    return FrameModes(pose, out, weight)


class MeasurementModel:
    """Gate, kernel and factors of a resolved config (:func:`~relocalize.backend.strategies.resolve_backend`).

    Attributes:
        kernel: the robust kernel of measurement factors (None: Gaussian).
        gate_thresholds: the χ² gate's threshold on the NIS by dimension (2, 3).
    """

    def __init__(self, config: BackendConfig) -> None:
        if config.kernel is None or config.gate_probability is None:
            raise ConfigError("MeasurementModel needs a resolved BackendConfig (see resolve_backend)")
        self.config = config
        if config.kernel == "adaptive-barron":
            raise ConfigError(
                "backend.kernel 'adaptive-barron': the online fit of Barron's shape is not part of the back "
                "end yet (relocalize.backend.barron.fit_barron_alpha fits it offline); use 'barron' with "
                "backend.barron_alpha"
            )
        if config.kernel_probability is None and config.kernel not in BARRON_KERNELS:
            kernel = make_kernel(config.kernel, config.kernel_threshold or 1.0)
            #: The kernel of a measurement factor by its dimension (2 position-only, 3 full pose).
            self.kernels = {2: kernel, 3: kernel}
        else:  # a threshold from a χ² probability of each dimension, or Barron's kernel
            self.kernels = {d: kernel_for(config, d) for d in (2, 3)}
        self.kernel = self.kernels[3]
        self.gate_thresholds = {d: chi2_quantile(config.gate_probability, d) for d in (2, 3)}
        self._mixtures: dict[int, tuple[FrameModes, MaxMixture]] = {}

    def mixture(self, modes: FrameModes) -> MaxMixture:
        """The max-mixture of a measurement's modes, with the null component at the gate's χ² quantile
        when gating is on (none when it is off)."""
        cached = self._mixtures.get(id(modes))
        if cached is not None and cached[0] is modes:
            return cached[1]
        dim = 3 if math.isfinite(float(modes.pose[0, 2])) else 2
        null = 0.5 * self.gate_thresholds[dim] if self.config.gate else None
        mixture = MaxMixture(modes.pose, modes.covariance, modes.weight, null)
        if len(self._mixtures) >= 8:  # the frames in flight; a frame's modes are asked for several times
            self._mixtures.pop(next(iter(self._mixtures)))
        self._mixtures[id(modes)] = (modes, mixture)
        return mixture

    def _kernel(
        self, dim: int, cov: FloatArray, state_cov_world: FloatArray | None
    ) -> gtsam.noiseModel.mEstimator.Base | None:
        """The kernel of a measurement factor of dimension ``dim``: none while ``state_cov_world`` (the
        predicted pose's covariance) is far less certain than the measurement ``cov``
        (``kernel_state_ratio``)."""
        if state_cov_world is not None and float(np.trace(state_cov_world[:2, :2])) > (
            self.config.kernel_state_ratio * float(np.trace(cov[:2, :2]))
        ):
            return None
        return self.kernels[dim]

    def factor(
        self, k: int, m: FloatArray, cov: FloatArray, state_cov_world: FloatArray | None = None
    ) -> gtsam.NonlinearFactor:
        """A single-mode measurement's factor on X(k) (kernel as :meth:`_kernel`)."""
        if math.isfinite(m[2]):
            return pose_prior_factor(X(k), m, cov, self._kernel(3, cov, state_cov_world))
        return position_prior_factor(X(k), m[:2], cov[:2, :2], self._kernel(2, cov, state_cov_world))

    def mixture_term(
        self, k: int, modes: FrameModes, state_cov_world: FloatArray | None = None
    ) -> MixtureTerm:
        """A multimodal measurement on X(k); its kernel as :meth:`_kernel` with the covariance of the mode
        of the smallest constant."""
        mixture = self.mixture(modes)
        kernel = self._kernel(mixture.dim, modes.covariance[mixture.best], state_cov_world)
        return MixtureTerm(k, mixture, kernel, modes.pose, modes.covariance)

    def add_measurement(
        self,
        graph: TermGraph,
        k: int,
        m: FloatArray,
        cov: FloatArray,
        state_cov_world: FloatArray | None = None,
        modes: FrameModes | None = None,
        at: FloatArray | None = None,
    ) -> None:
        """Add the measurement's factor on X(k) to ``graph``: a single-mode one's (:meth:`factor`), or a
        multimodal one's max-mixture — the factor of the component active at ``at`` (the value X(k)
        starts from; None: the mode of the smallest constant), or the Python max-mixture factor with
        ``mixture_factor = "custom"``."""
        if modes is None:
            graph.add(self.factor(k, m, cov, state_cov_world))
            return
        term = self.mixture_term(k, modes, state_cov_world)
        if self.config.mixture_factor == "custom":
            graph.add(max_mixture_factor(X(k), term.mixture, term.kernel))
            return
        start = term.pose[term.mixture.best] if at is None else at
        graph.add_term(term, term.choose(np.where(np.isfinite(start), start, 0.0)))

    def passes_gate(self, nis: float, dim: int) -> bool:
        """Whether a measurement with this NIS (of dimension ``dim``) passes the χ² gate (always, ungated)."""
        return not (self.config.gate and nis > self.gate_thresholds[dim])

    def innovation(
        self, pred: FloatArray, pred_cov_body: FloatArray, m: FloatArray, m_cov: FloatArray
    ) -> tuple[float, int]:
        """(NIS, dimension) of a measurement against a predicted pose and its body-axes covariance."""
        nis, _, dim = _innovation(pred, scalar.covariance_body_to_world(pred_cov_body, pred[2]), m, m_cov)
        return nis, dim

    def mixture_innovation(
        self, pred: FloatArray, pred_cov_body: FloatArray, modes: FrameModes
    ) -> tuple[float, int]:
        """(NIS, dimension) of the mode most likely under the prediction: argminᵢ −log wᵢ + ½ log det Sᵢ
        + ½ NISᵢ, with Sᵢ the innovation covariance of mode i."""
        p_world = scalar.covariance_body_to_world(pred_cov_body, pred[2])
        best, best_score, best_dim = math.nan, math.inf, 0
        for i in range(len(modes.weight)):
            nis, s, dim = _innovation(pred, p_world, modes.pose[i], modes.covariance[i])
            score = -math.log(float(modes.weight[i])) + 0.5 * math.log(scalar.determinant(s)) + 0.5 * nis
            if score < best_score:
                best, best_score, best_dim = nis, score, dim
        return best, best_dim

    def mode_at(self, pose: FloatArray, modes: FrameModes) -> tuple[int, float]:
        """(the mode a max-mixture chooses at ``pose``, −1 for the null component; the kernel's weight
        there, 0 for the null). The kernel weighs the chosen mode's Mahalanobis distance for the switched
        factor, and its whole whitened residual (the mode's constant included) for the custom one."""
        mixture = self.mixture(modes)
        i, w = mixture.active_at(np.asarray(pose, dtype=np.float64))
        if i < 0:
            return -1, 0.0
        offset = 2.0 * float(mixture.constants[i]) if self.config.mixture_factor == "custom" else 0.0
        distance = math.sqrt(float(w @ w) + offset)
        return i, kernel_weight(self.kernels[3 if math.isfinite(float(modes.pose[0, 2])) else 2], distance)

    def weight_at(self, pose: FloatArray, m: FloatArray, m_cov: FloatArray) -> float:
        """The kernel's weight of a measurement factor evaluated at ``pose``."""
        kernel = self.kernels[3 if math.isfinite(m[2]) else 2]
        if kernel is None:
            return 1.0
        if math.isfinite(m[2]):
            e = scalar.local_coordinates(m, pose)
            s = scalar.covariance_world_to_body(m_cov, m[2])
        else:
            e = pose[:2] - m[:2]
            s = m_cov[:2, :2]
        return kernel_weight(kernel, math.sqrt(max(scalar.mahalanobis2(e, s), 0.0)))

    def frame_factors(
        self,
        k: int,
        pred: FloatArray,
        pred_cov: FloatArray,
        delta: FloatArray,
        delta_cov: FloatArray,
        m: FloatArray | None,
        m_cov: FloatArray | None,
        modes: FrameModes | None = None,
    ) -> tuple[TermGraph, tuple[float, int] | None, bool]:
        """Frame k's new factors given its odometry prediction (pose, body-axes covariance): the odometry
        link, and the measurement when it passes the gate. Returns the factors, the measurement's (NIS,
        dimension) (None without one) and whether it is used. A measurement with ``modes`` always enters
        (as a max-mixture, whose null component is the gate; its component chosen at the prediction),
        with the NIS of the mode most likely under the prediction."""
        graph = TermGraph()
        graph.add(between_factor(X(k - 1), X(k), delta, delta_cov))
        if m is None:
            return graph, None, False
        assert m_cov is not None
        if modes is not None:
            pred_world = scalar.covariance_body_to_world(pred_cov, pred[2])
            self.add_measurement(graph, k, m, m_cov, pred_world, modes, at=pred)
            return graph, self.mixture_innovation(pred, pred_cov, modes), True
        nis, dim = self.innovation(pred, pred_cov, m, m_cov)
        use = self.passes_gate(nis, dim)
        if use:
            pred_world = scalar.covariance_body_to_world(pred_cov, pred[2])
            graph.add(self.factor(k, m, m_cov, pred_world))
        return graph, (nis, dim), use
