"""The replay's configuration schema: one frozen dataclass per part, merged by relocalize.config.resolve.

Every key is settable from a TOML file (``--config FILE``) and ``--set key=value``; the resolved config
(strategy presets filled in) is saved as ``config.toml`` next to every result.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from relocalize.backend import DEFAULT_STRATEGY, BackendConfig, resolve_backend
from relocalize.errors import ConfigError
from relocalize.odometry import AccumulatorConfig

#: Every output ``--outputs`` may name.
OUTPUTS: tuple[str, ...] = ("tum", "estimates", "metrics", "report", "mcap")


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


@dataclass(frozen=True)
class ReplayConfig:
    """Everything a replay needs besides its inputs.

    Attributes:
        prior: the initial prior.
        strategy: outlier-handling preset (``none``, ``robust``, ``gate``, ``kernel``, ``detect`` — the
            default: ``robust`` plus kidnap detection, docs/kidnap.md); explicit ``backend.*`` keys
            override it.
        backend: back-end settings (:class:`~relocalize.backend.BackendConfig`).
        accumulator: the odometry accumulator (mode, covariance source, noise model).
        measurements: measurement covariance scale and floors.
        odometry_stream: which odometry stream of the session (None: the 100 Hz one, else the relative).
        max_odometry_gap_s: measurements whose bracketing odometry rows are further apart than this are
            dropped (counted) rather than interpolated across the gap.
        outputs: the files to write, a subset of :data:`OUTPUTS`.
        progress: show a progress bar on long replays.
    """

    prior: PriorConfig = field(default_factory=PriorConfig)
    strategy: str = DEFAULT_STRATEGY
    backend: BackendConfig = field(default_factory=BackendConfig)
    accumulator: AccumulatorConfig = field(default_factory=AccumulatorConfig)
    measurements: MeasurementConfig = field(default_factory=MeasurementConfig)
    odometry_stream: str | None = None
    max_odometry_gap_s: float = 1.0
    outputs: tuple[str, ...] = OUTPUTS
    progress: bool = False

    def resolved(self) -> ReplayConfig:
        """This config with the strategy's keys filled into ``backend`` and every value checked.

        Raises:
            ConfigError: an unknown strategy, output or prior mode, or a value out of range.
        """
        unknown = sorted(set(self.outputs) - set(OUTPUTS))
        if unknown:
            raise ConfigError(f"outputs: unknown output {unknown[0]!r}; expected a subset of {list(OUTPUTS)}")
        parse_prior_mode(self.prior.mode)
        if self.prior.first_inflation < 1.0:
            raise ConfigError(f"prior.first_inflation must be >= 1, got {self.prior.first_inflation}")
        if self.prior.sigmas is not None and not all(s > 0 and math.isfinite(s) for s in self.prior.sigmas):
            raise ConfigError(f"prior.sigmas must be positive, got {self.prior.sigmas}")
        if not all(math.isfinite(v) for v in self.prior.offset):
            raise ConfigError(f"prior.offset must be finite, got {self.prior.offset}")
        m = self.measurements
        if not m.covariance_scale > 0 or m.floor_position_sigma_m < 0 or m.floor_heading_sigma_rad < 0:
            raise ConfigError("measurements: covariance_scale must be > 0 and the floors >= 0")
        if not self.max_odometry_gap_s > 0:
            raise ConfigError(f"max_odometry_gap_s must be > 0, got {self.max_odometry_gap_s}")
        return dataclasses.replace(self, backend=resolve_backend(self.strategy, self.backend))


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
        raise ConfigError(f"prior.mode: expected first, truth, none or X,Y,THETA (m, m, rad), got {mode!r}")
    return (values[0], values[1], values[2])


def parse_triple(text: str, what: str) -> tuple[float, float, float]:
    """``"A,B,C"`` → three floats (for ``--prior-offset`` and ``--prior-sigmas``)."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ConfigError(f"{what}: expected three comma-separated numbers, got {text!r}")
    return (values[0], values[1], values[2])
