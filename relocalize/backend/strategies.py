"""Back-end settings and the named strategy presets.

A strategy is a preset of the outlier-handling keys (robust kernel, its threshold, χ² gating); any of
those keys given explicitly in :class:`BackendConfig` overrides the preset (``None`` means "take it from
the strategy"). :func:`resolve_backend` turns the pair into a fully explicit config, the one the back end
runs, at run time: a saved config keeps the pair (and records the resolved keys apart, in
``config.toml``'s ``[resolved]`` table), so another strategy on top of it means that strategy.

Presets:

- ``none``: plain Gaussian factors, no gating (PoseNet++).
- ``robust``: Dynamic Covariance Scaling (DCS, Φ = 1 on the squared Mahalanobis norm,
  its authors' value) on every measurement factor *and* χ² gating at p = 0.9999 of each measurement's
  innovation. The gate removes the gross outliers before they reach the graph (and counts them); DCS
  scales the covariance of the measurements that pass by min(1, 2Φ/(Φ + χ²))², which keeps pose
  regressors' frequent 2–4 σ errors (correlated in time, so worth less than their stated covariance
  says) from dragging the estimate.
- ``gate``: χ² gating at p = 0.999, Gaussian factors for what passes.
- ``kernel``: the Cauchy kernel alone (threshold 2.3849), no gating.
- ``detect`` (the default): ``robust`` plus kidnap detection and recovery
  (:mod:`relocalize.backend.kidnap`): a run of gated measurements that agree with each other once
  odometry is taken into account is declared a kidnap; the odometry link into it is cut and the pose
  restarts from those measurements. ``robust`` never recovers from a kidnap or a wrong prior (0 of 16
  teleports, docs/results.md "Kidnapped-robot recovery"); ``detect`` recovers them at the same accuracy
  on kidnap-free sessions without look-alike places, at a cost in look-alike places (docs/kidnap.md).

Why ``robust``'s outlier handling is what it is is measured in docs/backend.md (real NCLT data, a
realistic synthetic regressor, and a calibrated one).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from relocalize.backend.kernels import DEFAULT_KERNEL_THRESHOLDS, KERNELS
from relocalize.backend.kidnap import KidnapConfig, check_kidnap_config
from relocalize.config import check_values
from relocalize.errors import ConfigError, quoted

SmootherKind = Literal["fixed-lag", "isam2"]
FinalSmoothing = Literal["batch", "none"]
MixtureFactor = Literal["switched", "custom"]


@dataclass(frozen=True)
class BackendConfig:
    """Settings of the factor-graph back end.

    Attributes:
        kernel: robust kernel on measurement factors: none, huber, cauchy, geman-mcclure, dcs, barron,
            adaptive-barron (:mod:`relocalize.backend.barron`; no preset uses them) (None: the strategy's).
        kernel_threshold: the kernel's tuning constant on the whitened error norm (Mahalanobis distance
            under the measurement's own covariance); None: the strategy's, else the kernel's default.
        gate: χ²-gate each measurement's innovation against its innovation covariance (None: strategy's).
        gate_probability: χ² probability of the gate, with the measurement's own dimension (3 or 2).
        down_weight_below: a measurement whose kernel weight at the updated estimate is below this is
            reported as ``down-weighted`` rather than ``used``. A kernel weight lies in [0, 1] (1: the
            full Gaussian weight), so this is in [0, 1]: 0 reports none as down-weighted.
        smoother: ``fixed-lag`` (gtsam.IncrementalFixedLagSmoother, bounded work per update) or ``isam2``
            (plain iSAM2 over the whole session; work grows with the session).
        lag_frames: the fixed-lag smoother's window, in measurement frames.
        hold_heading_sigma_rad: while the newest pose's heading σ exceeds this (an uninformative initial
            heading not yet settled by motion), no frame leaves the fixed-lag window, so none is
            marginalized at an undetermined linearization point. 0.02 rad (≈ 1.1°): a heading error of
            that size moves a pose 50 m along the path by 1 m, a tenth of a typical regressor σ and no
            more than odometry drifts over that distance. With position-only measurements of σ = 10 m
            (the NCLT fixture) the heading never gets that certain, and the hold runs its full
            ``hold_max_frames``.
        hold_max_frames: the longest such hold, in frames (bounds the work of a hold).
        relinearize_threshold: iSAM2 relinearization threshold (tangent-space units).
        relinearize_skip: iSAM2 checks for relinearization every this many updates.
        final_smoothing: ``batch`` (Levenberg–Marquardt on the whole graph, all factors kept) or ``none``.
        final_max_iterations: LM iteration limit of the final smoothing.
        final_relative_error_tol: LM relative error decrease at which the final smoothing stops. 1e-6:
            with robust kernels LM needs twice the iterations for 1e-10 (14 against 7 on a 20,000-frame
            session, 2.8 s against 1.5 s) for changes far below a millimetre.
        min_variance: eigenvalue floor applied to every covariance before it becomes a noise model.
        init_window: ``--prior none``: number of consecutive mutually consistent measurements that start
            the global localization.
        init_probability: χ² probability of that consistency test.
        init_min_travel_m: ``--prior none`` with position-only measurements: the window must span at least
            this distance (the heading is unobservable without motion).
        kernel_state_ratio: the robust kernel is put on a measurement factor only while the predicted
            position variance (trace, world axes) is at most this many times the measurement's; a state
            much less certain than the measurement (a loose initial prior) takes the measurements that
            pass the gate as plain Gaussian factors. A kernel judges a residual by the measurement's
            covariance alone, so with a loose prior far off every correct measurement sits in its flat
            tail and never pulls the estimate in; the gate, whose innovation covariance includes the
            state's uncertainty, is then the outlier test (as in graduated non-convexity, the kernel
            starts convex). 25 = a state σ five times the measurement's.
        kernel_probability: the kernel's threshold as a χ² probability of each measurement's own
            dimension d (2 or 3): Φ = χ²_d(p) for dcs, c = √χ²_d(p) for the others
            (:func:`~relocalize.backend.barron.dof_kernel_threshold`). None (every preset): the fixed
            ``kernel_threshold``; the two are exclusive.
        barron_alpha: the shape α of the ``barron`` kernel (2: Gaussian, 0: Cauchy, −2: Geman–McClure),
            and the shape ``adaptive-barron`` starts from before its first fit.
        barron_alpha_min: the lowest shape ``adaptive-barron`` fits (its α grid is [this, 2]).
        mixture_factor: how a multimodal measurement's max-mixture enters the graph: ``switched``
            (the chosen mode's compiled factor, re-chosen from the estimate after every update and between
            rounds of the final smoothing, :mod:`~relocalize.backend.mixtures`) or ``custom`` (one Python
            ``gtsam.CustomFactor`` re-choosing at every linearization: the reference, several times
            slower; its kernel weighs the whole residual, the mode's constant included).
        detect_kidnaps: run the kidnap detector (None: the strategy's; only ``detect`` turns it on).
        kidnap: the detector's thresholds (:class:`~relocalize.backend.kidnap.KidnapConfig`).
    """

    kernel: str | None = None
    kernel_threshold: float | None = None
    gate: bool | None = None
    gate_probability: float | None = None
    down_weight_below: float = 0.5
    smoother: SmootherKind = "fixed-lag"
    lag_frames: int = 50
    hold_heading_sigma_rad: float = 0.02
    hold_max_frames: int = 1000
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 1
    final_smoothing: FinalSmoothing = "batch"
    final_max_iterations: int = 100
    final_relative_error_tol: float = 1e-6
    min_variance: float = 1e-12
    init_window: int = 3
    init_probability: float = 0.99
    init_min_travel_m: float = 5.0
    kernel_state_ratio: float = 25.0
    kernel_probability: float | None = None
    barron_alpha: float = 0.0
    barron_alpha_min: float = -10.0
    mixture_factor: MixtureFactor = "switched"
    detect_kidnaps: bool | None = None
    kidnap: KidnapConfig = field(default_factory=KidnapConfig)


#: The presets: outlier-handling keys per strategy name.
STRATEGIES: dict[str, dict[str, Any]] = {
    "none": {"kernel": "none", "gate": False, "gate_probability": 0.999},
    "robust": {"kernel": "dcs", "gate": True, "gate_probability": 0.9999},
    "gate": {"kernel": "none", "gate": True, "gate_probability": 0.999},
    "kernel": {"kernel": "cauchy", "gate": False, "gate_probability": 0.999},
    "detect": {"kernel": "dcs", "gate": True, "gate_probability": 0.9999, "detect_kidnaps": True},
}
DEFAULT_STRATEGY = "detect"
#: Every key a preset sets (or, for ``kernel_threshold``, the kernel's default fills in).
STRATEGY_KEYS: tuple[str, ...] = ("kernel", "kernel_threshold", "gate", "gate_probability", "detect_kidnaps")


def resolve_backend(strategy: str, config: BackendConfig) -> BackendConfig:
    """``config`` with every ``None`` key filled from the preset ``strategy``; values checked.

    Raises:
        ConfigError: unknown strategy or kernel, or a value out of range.
    """
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {quoted(strategy)}; expected one of {sorted(STRATEGIES)}")
    preset = STRATEGIES[strategy]
    changes: dict[str, Any] = {}
    for key, value in preset.items():
        if getattr(config, key) is None:
            changes[key] = value
    out = dataclasses.replace(config, **changes)
    if out.detect_kidnaps is None:
        out = dataclasses.replace(out, detect_kidnaps=False)
    if out.kernel not in KERNELS:
        raise ConfigError(
            f"backend.kernel: unknown kernel {quoted(out.kernel)}; expected one of {list(KERNELS)}"
        )
    if out.kernel_probability is not None and out.kernel_threshold is not None:
        raise ConfigError(
            "backend.kernel_probability and backend.kernel_threshold are exclusive (the threshold follows "
            f"each measurement's dimension from the probability); got both, {quoted(out.kernel_probability)} "
            f"and {quoted(out.kernel_threshold)}"
        )
    if out.kernel_probability is not None and out.kernel == "none":
        raise ConfigError("backend.kernel_probability needs a robust kernel; backend.kernel is 'none'")
    if out.kernel_threshold is None and out.kernel != "none" and out.kernel_probability is None:
        out = dataclasses.replace(out, kernel_threshold=DEFAULT_KERNEL_THRESHOLDS[str(out.kernel)])
    _check(out)
    return out


def _check(c: BackendConfig) -> None:
    """Every value in range; a NaN fails each comparison below, so it is refused too."""
    check_values(c, "backend.")
    if c.kernel_threshold is not None and not c.kernel_threshold > 0:
        raise ConfigError(f"backend.kernel_threshold must be > 0, got {quoted(c.kernel_threshold)}")
    if c.gate_probability is None or not 0.0 < c.gate_probability < 1.0:
        raise ConfigError(f"backend.gate_probability must be in (0, 1), got {quoted(c.gate_probability)}")
    if not 0.0 <= c.down_weight_below <= 1.0:
        weight = quoted(c.down_weight_below)
        raise ConfigError(f"backend.down_weight_below must be in [0, 1] (a kernel weight), got {weight}")
    if not 0.0 < c.init_probability < 1.0:
        raise ConfigError(f"backend.init_probability must be in (0, 1), got {quoted(c.init_probability)}")
    _check_at_least(c, {"lag_frames": 2, "relinearize_skip": 1, "init_window": 2, "final_max_iterations": 1})
    _check_at_least(c, {"hold_max_frames": 0, "hold_heading_sigma_rad": 0.0, "init_min_travel_m": 0.0})
    _check_at_least(c, {"relinearize_threshold": 0.0, "final_relative_error_tol": 0.0})
    if c.smoother not in ("fixed-lag", "isam2"):
        raise ConfigError(f"backend.smoother must be fixed-lag or isam2, got {quoted(c.smoother)}")
    if c.final_smoothing not in ("batch", "none"):
        raise ConfigError(f"backend.final_smoothing must be batch or none, got {quoted(c.final_smoothing)}")
    if c.mixture_factor not in ("switched", "custom"):
        kind = quoted(c.mixture_factor)
        raise ConfigError(f"backend.mixture_factor must be switched or custom, got {kind}")
    if not c.kernel_state_ratio > 0:
        raise ConfigError(f"backend.kernel_state_ratio must be > 0, got {quoted(c.kernel_state_ratio)}")
    if c.kernel_probability is not None and not 0.0 < c.kernel_probability < 1.0:
        raise ConfigError(f"backend.kernel_probability must be in (0, 1), got {quoted(c.kernel_probability)}")
    if not c.barron_alpha_min < 1.9:
        raise ConfigError(f"backend.barron_alpha_min must be < 1.9, got {quoted(c.barron_alpha_min)}")
    if not c.barron_alpha_min <= c.barron_alpha <= 2.0:
        raise ConfigError(
            f"backend.barron_alpha must be in [backend.barron_alpha_min, 2] = [{c.barron_alpha_min:g}, 2], "
            f"got {quoted(c.barron_alpha)}"
        )
    if not c.min_variance > 0:
        raise ConfigError(f"backend.min_variance must be > 0, got {quoted(c.min_variance)}")
    check_kidnap_config(c.kidnap)


def _check_at_least(c: BackendConfig, lows: dict[str, float]) -> None:
    for key, low in lows.items():
        value = getattr(c, key)
        if not value >= low:
            raise ConfigError(f"backend.{key} must be >= {low:g}, got {quoted(value)}")
