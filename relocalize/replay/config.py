"""The replay's configuration schema: one frozen dataclass per part, merged by relocalize.config.resolve.

Every key is settable from a TOML file (``--config FILE``) and ``--set key=value``. The config keeps
what the user gave: a strategy preset is resolved at run time (:meth:`ReplayConfig.backend_config`), never
frozen into the ``backend`` keys it expands to, so a saved config with ``--set strategy=…`` on top means
the named strategy. ``config.toml`` beside every result (:func:`config_document`) holds these keys and,
in a ``[resolved]`` table that ``--config`` does not read back, what the strategy resolved to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from relocalize.backend import DEFAULT_STRATEGY, BackendConfig, resolve_backend
from relocalize.backend.strategies import STRATEGY_KEYS
from relocalize.config import RESOLVED_TABLE, check_sigma, check_values, to_dict
from relocalize.errors import ConfigError, quoted
from relocalize.evaluation import DEFAULT_MAX_GROUNDTRUTH_GAP_US
from relocalize.odometry import AccumulatorConfig

#: Every output ``--outputs`` may name.
OUTPUTS: tuple[str, ...] = ("tum", "estimates", "metrics", "report", "mcap")
#: Largest gap setting (s) accepted: about 30 years, far beyond any log, small enough for int64 µs.
MAX_GAP_S = 1e9


@dataclass(frozen=True)
class PriorConfig:
    """The prior on the first frame (``--prior``, ``--prior-offset``, ``--prior-sigmas``).

    Attributes:
        mode: ``first`` (the first measurement, covariance inflated by ``first_inflation``), ``truth``
            (ground truth at the first frame), ``none`` (global localization from the first mutually
            consistent measurements) or an explicit pose ``"X,Y,THETA"`` (m, m, rad, world frame).
        offset: (dx m, dy m, dθ rad) added in world axes to the prior's pose (x+dx, y+dy, θ+dθ).
        sigmas: (σx m, σy m, σθ rad) of the prior, world axes; None: the mode's default (``first``: the
            inflated measurement covariance; ``truth`` / explicit: ``default_sigmas``).
        first_inflation: ``first``: factor on the first measurement's covariance (variance units). 4
            (σ × 2): the prior is one measurement, so it must not be trusted more than the measurements
            that follow — and a single regressor output is more often an outlier than an average one.
        default_sigmas: σ of a ``truth`` or explicit prior when ``sigmas`` is not given.
        uninformative_heading_sigma_rad: ``first`` with a position-only measurement: σ of the heading
            prior around 0 rad; π makes it uninformative, and the solver settles the heading from motion.
    """

    mode: str = "first"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigmas: tuple[float, float, float] | None = None
    first_inflation: float = 4.0
    default_sigmas: tuple[float, float, float] = (1.0, 1.0, 0.1)
    uninformative_heading_sigma_rad: float = math.pi


@dataclass(frozen=True)
class MeasurementConfig:
    """How measurement covariances are conditioned before use.

    Attributes:
        covariance_scale: factor on every measurement covariance (variance units); the sweeps vary it.
        floor_position_sigma_m: the position block's eigenvalues are raised to at least this σ².
        floor_heading_sigma_rad: the heading variance is raised to at least this σ².
        fallback_sigmas: (σx m, σy m, σθ rad) for measurements-file rows whose covariance fields are
            empty; None makes such rows an error.
    """

    covariance_scale: float = 1.0
    floor_position_sigma_m: float = 0.0
    floor_heading_sigma_rad: float = 0.0
    fallback_sigmas: tuple[float, float, float] | None = None


#: The trust modes ``[trust] mode`` may name.
TRUST_MODES: tuple[str, ...] = ("off", "scale", "inflate")


@dataclass(frozen=True)
class TrustSettings:
    """How far to believe the measurements (``[trust]`` keys).

    Attributes:
        mode: ``off``, ``scale`` or ``inflate`` (:mod:`relocalize.replay.trust`).
        window_s: the fit's window: the measurements of the last this many seconds before a frame.
        min_window_s: no estimate (stated covariances) until this many seconds of measurements precede.
        update_every_s: seconds of measurements between refits.
        max_baseline_s: the longest baseline of the fit (it should exceed a few correlation times).
        max_odometry_scale: the highest odometry covariance scale s the fit may give: a stated odometry
            covariance is often wrong by a few times (NCLT's default model ≈ 6× too large in variance), but
            without a bound an error of the measurements correlated beyond the baselines is explained
            as odometry drift.
        min_scale: lowest factor on a stated covariance (variance units); below 1 the data may trust
            a measurement more than its stated covariance says.
        max_scale: highest factor (variance units).
        guard: the do-no-harm guard.
        warmup_factor: factor on the stated covariance (variance units) of the frames before the first
            estimate (``min_window_s``): 1 believes the stated covariance until the data say otherwise, a
            large one follows odometry from the prior until they do.
        guard_max_odometry_scale: the guard compares with the odometry covariance scaled by the fitted s
            clipped to [1, this]: 1 (the default) takes the stated odometry covariance, so that a large
            fitted s — how an error correlated beyond the baselines shows — cannot vouch for the
            measurements.
        guard_ratio: the guard acts when the measurements' part of the disagreement is at least this
            many times the odometry's.
        guard_window_s: while guarded, the measurements of this many seconds count as one.
    """

    mode: str = "off"
    window_s: float = 600.0
    min_window_s: float = 120.0
    update_every_s: float = 30.0
    max_baseline_s: float = 60.0
    max_odometry_scale: float = 100.0
    min_scale: float = 0.5
    max_scale: float = 1e6
    guard: bool = False
    warmup_factor: float = 1.0
    guard_max_odometry_scale: float = 1.0
    guard_ratio: float = 1.0
    guard_window_s: float = 600.0

    def check(self) -> None:
        """Raises ConfigError for an unknown mode or a value out of range."""
        if self.mode not in TRUST_MODES:
            raise ConfigError(f"trust.mode: expected one of {list(TRUST_MODES)}, got {quoted(self.mode)}")
        for key in (
            "window_s",
            "min_window_s",
            "update_every_s",
            "max_baseline_s",
            "max_odometry_scale",
            "min_scale",
            "warmup_factor",
            "guard_ratio",
            "guard_window_s",
        ):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"trust.{key} must be a finite number > 0, got {quoted(value)}")
        if not self.min_window_s <= self.window_s:
            raise ConfigError(
                f"trust.min_window_s ({self.min_window_s:g}) must be at most trust.window_s "
                f"({self.window_s:g})"
            )
        if not self.min_scale <= self.max_scale:
            raise ConfigError(f"trust.max_scale must be ≥ trust.min_scale, got {quoted(self.max_scale)}")
        if not self.guard_max_odometry_scale > 0:
            raise ConfigError(
                f"trust.guard_max_odometry_scale must be > 0, got {quoted(self.guard_max_odometry_scale)}"
            )

    @property
    def active(self) -> bool:
        """Whether anything is estimated (a mode other than ``off``, or the guard)."""
        return self.mode != "off" or self.guard


@dataclass(frozen=True)
class ReplayConfig:
    """Everything a replay needs besides its inputs.

    Attributes:
        prior: the initial prior.
        strategy: outlier-handling preset (``none``, ``robust``, ``gate``, ``kernel``, ``detect`` — the
            default: ``robust`` plus kidnap detection, docs/kidnap.md); explicit ``backend.*`` keys
            override it. Resolved at run time by :meth:`backend_config`.
        backend: back-end settings (:class:`~relocalize.backend.BackendConfig`) as given: the keys left
            None are the strategy's.
        accumulator: the odometry accumulator (mode, covariance source, noise model).
        measurements: measurement covariance scale and floors.
        trust: the measurements' covariances rescaled by what their disagreement with odometry
            supports, and the do-no-harm guard (:mod:`relocalize.replay.trust`).
        odometry_stream: which odometry stream of the session (None: the 100 Hz one, else the relative).
        max_odometry_gap_s: measurements whose bracketing odometry rows are further apart than this are
            dropped (counted) rather than interpolated across the gap.
        max_groundtruth_gap_s: frames whose bracketing ground-truth rows are further apart than this are
            not scored (left out of every error and NEES statistic, counted in metrics.json's
            ``groundtruth_coverage``) rather than compared with a line drawn across the gap.
        outputs: the files to write, a subset of :data:`OUTPUTS`.
        progress: show a progress bar on long replays.
    """

    prior: PriorConfig = field(default_factory=PriorConfig)
    strategy: str = DEFAULT_STRATEGY
    backend: BackendConfig = field(default_factory=BackendConfig)
    accumulator: AccumulatorConfig = field(default_factory=AccumulatorConfig)
    measurements: MeasurementConfig = field(default_factory=MeasurementConfig)
    trust: TrustSettings = field(default_factory=TrustSettings)
    odometry_stream: str | None = None
    max_odometry_gap_s: float = 1.0
    max_groundtruth_gap_s: float = DEFAULT_MAX_GROUNDTRUTH_GAP_US / 1e6
    outputs: tuple[str, ...] = OUTPUTS
    progress: bool = False

    def resolved(self) -> ReplayConfig:
        """This config, unchanged, once every value is checked: ready to run. The strategy's preset
        is checked too but not filled into ``backend`` (:meth:`backend_config` does that at run time).

        Raises:
            ConfigError: an unknown strategy, output or prior mode, or a value out of range (NaN and
                inf anywhere, a sigma beyond :data:`~relocalize.config.MAX_SIGMA`).
        """
        check_values(self)
        unknown = sorted(set(self.outputs) - set(OUTPUTS))
        if unknown:
            raise ConfigError(
                f"outputs: unknown output {quoted(unknown[0])}; expected a subset of {list(OUTPUTS)}"
            )
        parse_prior_mode(self.prior.mode)
        p = self.prior
        if p.first_inflation < 1.0:
            raise ConfigError(f"prior.first_inflation must be >= 1, got {quoted(p.first_inflation)}")
        for i, s in enumerate(p.sigmas or ()):
            check_sigma(s, f"prior.sigmas[{i}]")
        for i, s in enumerate(p.default_sigmas):
            check_sigma(s, f"prior.default_sigmas[{i}]")
        check_sigma(p.uninformative_heading_sigma_rad, "prior.uninformative_heading_sigma_rad")
        m = self.measurements
        if not m.covariance_scale > 0:
            raise ConfigError(f"measurements.covariance_scale must be > 0, got {quoted(m.covariance_scale)}")
        check_sigma(m.floor_position_sigma_m, "measurements.floor_position_sigma_m", positive=False)
        check_sigma(m.floor_heading_sigma_rad, "measurements.floor_heading_sigma_rad", positive=False)
        for i, s in enumerate(m.fallback_sigmas or ()):
            check_sigma(s, f"measurements.fallback_sigmas[{i}]")
        self.trust.check()
        if not self.max_odometry_gap_s > 0:
            raise ConfigError(f"max_odometry_gap_s must be > 0, got {quoted(self.max_odometry_gap_s)}")
        if not 0 < self.max_groundtruth_gap_s <= MAX_GAP_S:
            raise ConfigError(
                f"max_groundtruth_gap_s must be > 0 and at most {MAX_GAP_S:g} s, "
                f"got {self.max_groundtruth_gap_s!r}"
            )
        self.backend_config()
        return self

    def backend_config(self) -> BackendConfig:
        """The back end's config: ``backend`` with the keys it leaves None taken from ``strategy``.

        Raises:
            ConfigError: an unknown strategy or kernel, or a back-end value out of range.
        """
        return resolve_backend(self.strategy, self.backend)


def config_document(config: ReplayConfig) -> dict[str, Any]:
    """``config.toml``'s content: the config's keys as given, and a ``[resolved]`` table recording what
    the strategy resolved to (``[resolved.backend]``: every key a preset sets, whether the user or the
    preset gave it). :func:`relocalize.config.resolve` leaves that table out when it reads the file back,
    so the preset is resolved again on the next run.
    """
    backend = config.backend_config()
    resolved = {k: getattr(backend, k) for k in STRATEGY_KEYS if getattr(backend, k) is not None}
    return {**to_dict(config), RESOLVED_TABLE: {"backend": resolved}}


def parse_prior_mode(mode: str) -> tuple[float, float, float] | None:
    """The explicit pose of a ``"X,Y,THETA"`` mode, None for ``first``/``truth``/``none``.

    Raises:
        ConfigError: anything else.
    """
    if mode in ("first", "truth", "none"):
        return None
    parts = mode.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(
            f"prior.mode: expected first, truth, none or X,Y,THETA (m, m, rad), got {quoted(mode)}"
        )
    return (values[0], values[1], values[2])


def parse_triple(text: str, what: str) -> tuple[float, float, float]:
    """``"A,B,C"`` → three floats (for ``--prior-offset`` and ``--prior-sigmas``)."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{what}: expected three comma-separated finite numbers, got {quoted(text)}")
    return (values[0], values[1], values[2])
