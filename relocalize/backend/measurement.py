"""How the back end treats one measurement: its innovation against a predicted pose, the χ² gate, the
robust kernel, and the factors a frame brings (odometry link plus the measurement when it passes).

A measurement is a full pose (x, y, θ) with a world-axes covariance, or position-only (θ NaN, only the 2×2
block read). Its innovation is computed against the predicted pose (covariance on the pose's own axes,
rotated to world axes here); the squared Mahalanobis distance is the NIS, with the measurement's own
dimension (3 or 2), and the gate rejects it above the χ² quantile ``gate_probability``. Conventions:
docs/backend.md ("Measurement handling").
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.factors import (
    between_factor,
    kernel_weight,
    make_kernel,
    pose_prior_factor,
    position_prior_factor,
)
from relocalize.backend.strategies import BackendConfig
from relocalize.errors import ConfigError
from relocalize.stats import chi2_quantile

FloatArray = NDArray[np.float64]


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
        self.kernel = make_kernel(config.kernel, config.kernel_threshold or 1.0)
        self.gate_thresholds = {d: chi2_quantile(config.gate_probability, d) for d in (2, 3)}

    def factor(
        self, k: int, m: FloatArray, cov: FloatArray, state_cov_world: FloatArray | None = None
    ) -> gtsam.NonlinearFactor:
        """The measurement's factor on X(k); without the kernel while ``state_cov_world`` (the predicted
        pose's covariance) is far less certain than the measurement (``kernel_state_ratio``)."""
        kernel = self.kernel
        if state_cov_world is not None and float(np.trace(state_cov_world[:2, :2])) > (
            self.config.kernel_state_ratio * float(np.trace(cov[:2, :2]))
        ):
            kernel = None
        if math.isfinite(m[2]):
            return pose_prior_factor(X(k), m, cov, kernel)
        return position_prior_factor(X(k), m[:2], cov[:2, :2], kernel)

    def passes_gate(self, nis: float, dim: int) -> bool:
        """Whether a measurement with this NIS (of dimension ``dim``) passes the χ² gate (always, ungated)."""
        return not (self.config.gate and nis > self.gate_thresholds[dim])

    def innovation(
        self, pred: FloatArray, pred_cov_body: FloatArray, m: FloatArray, m_cov: FloatArray
    ) -> tuple[float, int]:
        """(NIS, dimension) of a measurement against a predicted pose and its body-axes covariance."""
        p_world = scalar.covariance_body_to_world(pred_cov_body, pred[2])
        if math.isfinite(m[2]):
            nu = np.array([m[0] - pred[0], m[1] - pred[1], scalar.wrap(m[2] - pred[2])])
            s = p_world + m_cov
            dim = 3
        else:
            nu = m[:2] - pred[:2]
            s = p_world[:2, :2] + m_cov[:2, :2]
            dim = 2
        return scalar.mahalanobis2(nu, s), dim

    def weight_at(self, pose: FloatArray, m: FloatArray, m_cov: FloatArray) -> float:
        """The kernel's weight of a measurement factor evaluated at ``pose``."""
        if self.kernel is None:
            return 1.0
        if math.isfinite(m[2]):
            e = scalar.local_coordinates(m, pose)
            s = scalar.covariance_world_to_body(m_cov, m[2])
        else:
            e = pose[:2] - m[:2]
            s = m_cov[:2, :2]
        return kernel_weight(self.kernel, math.sqrt(max(scalar.mahalanobis2(e, s), 0.0)))

    def frame_factors(
        self,
        k: int,
        pred: FloatArray,
        pred_cov: FloatArray,
        delta: FloatArray,
        delta_cov: FloatArray,
        m: FloatArray | None,
        m_cov: FloatArray | None,
    ) -> tuple[gtsam.NonlinearFactorGraph, tuple[float, int] | None, bool]:
        """Frame k's new factors given its odometry prediction (pose, body-axes covariance): the odometry
        link, and the measurement when it passes the gate. Returns the factors, the measurement's (NIS,
        dimension) (None without one) and whether it is used."""
        graph = gtsam.NonlinearFactorGraph()
        graph.add(between_factor(X(k - 1), X(k), delta, delta_cov))
        if m is None:
            return graph, None, False
        assert m_cov is not None
        nis, dim = self.innovation(pred, pred_cov, m, m_cov)
        use = self.passes_gate(nis, dim)
        if use:
            pred_world = scalar.covariance_body_to_world(pred_cov, pred[2])
            graph.add(self.factor(k, m, m_cov, pred_world))
        return graph, (nis, dim), use
