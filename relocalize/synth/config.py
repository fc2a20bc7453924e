"""Configuration schema of the synthetic NCLT-style world (one frozen dataclass per component).

Units are in the field names (``_m`` metres, ``_s`` seconds, ``_rad`` radians, ``_hz`` hertz,
``_deg`` degrees at the boundary only). Files and ``--set key=value`` overrides are merged by
:func:`relocalize.config.resolve` into :class:`SynthConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal


@dataclass(frozen=True)
class WorldConfig:
    """The campus: a grid of roads with buildings in the blocks, an open field, look-alike blocks.

    The world frame is NED like NCLT's: x north, y east, θ from x toward y (clockwise seen from above).
    """

    extent_x_m: float = 150.0
    """North–south size of the campus."""
    extent_y_m: float = 300.0
    """East–west size of the campus."""
    block_m: float = 37.5
    """Nominal road-grid spacing (blocks are extent / round(extent / block_m))."""
    road_width_m: float = 7.0
    building_setback_m: float = 2.5
    """Gap between a road's edge and the buildings of a block."""
    building_height_m: tuple[float, float] = (7.0, 20.0)
    floor_height_m: float = 3.5
    l_shape_probability: float = 0.35
    two_building_probability: float = 0.35
    field_blocks: tuple[int, int] = (2, 3)
    """Size (blocks north, blocks east) of the open featureless field; (0, 0) for none."""
    alias_pairs: int = 1
    """Number of look-alike copies of a group of blocks (buildings, textures, trees, poles)."""
    alias_group_blocks: tuple[int, int] = (2, 2)
    """Size (blocks north, blocks east) of a look-alike group."""
    trees_per_block: float = 3.0
    poles_per_road_m: float = 1.0 / 30.0
    removed_edge_fraction: float = 0.12
    """Fraction of grid road edges removed (keeping the network connected, every node on a loop)."""
    texels_per_m: float = 6.0
    featureless_distance_m: float = 22.0
    """A point farther than this from every facade is featureless."""
    alias_distance_m: float = 14.0
    """A point is aliased when a look-alike facade, and no other facade, is nearer than this."""
    ground_resolution_m: float = 0.5


@dataclass(frozen=True)
class CameraConfig:
    """The ray-cast camera ring (Ladybug3-like).

    Azimuths are measured in the body frame from forward toward the right (+y body), in degrees.
    """

    height_px: int = 64
    width_px: int = 256
    hfov_deg: float = 100.0
    mount_height_m: float = 1.5
    max_range_m: float = 90.0
    cameras: tuple[int, ...] = (5,)
    """Which cameras the session renders (NCLT numbering; 5 faces forward)."""
    azimuth_deg: tuple[float, float, float, float, float] = (-71.0, -143.0, 145.0, 73.0, 0.0)
    """Azimuth of Cam1..Cam5."""
    rate_hz: float = 5.0
    jitter_us: int = 3000
    drop_probability: float = 0.02
    sensor_noise_dn: float = 2.0
    """Standard deviation of the per-pixel sensor noise, in 8-bit digital numbers."""
    fog_distance_m: float = 35.0
    """Distance at which a surface keeps 1/e of its contrast against the haze."""
    fog_exponent: float = 4.0
    """Shape of the haze: a surface at distance d keeps exp(−(d / fog_distance_m) ** fog_exponent) of its
    contrast (1: Beer–Lambert; larger: near surfaces clear, far ones hidden sooner). The default keeps
    90 % at 20 m (the street facades), 37 % at 35 m, 2 % at 50 m: the buildings 25–50 m beyond the open
    field fade out."""


@dataclass(frozen=True)
class RouteConfig:
    """Routes over the path network and the Segway-like speed profile."""

    duration_s: float = 900.0
    planner: Literal["goals", "walk"] = "goals"
    """``goals``: shortest paths to random goals spread over the campus; ``walk``: a random walk that
    prefers unused edges (stays nearer the start)."""
    speed_m_s: tuple[float, float] = (0.5, 1.8)
    mean_speed_m_s: float = 1.2
    speed_correlation_s: float = 8.0
    acceleration_m_s2: float = 0.6
    turn_rate_rad_s: float = 0.9
    turn_in_place_rad: float = 0.7
    """A heading error larger than this makes the robot stop and turn in place."""
    stops_per_min: float = 0.6
    stop_duration_s: tuple[float, float] = (2.0, 8.0)
    lateral_offset_m: tuple[float, float] = (-1.5, 1.5)
    """Per-session offset to the right of the road centre line."""
    waypoint_radius_m: float = 1.0
    gt_rate_hz: float = 100.0
    gt_jitter_us: int = 400
    odometry_offset_us: int = 3000
    """Odometry rows are stamped this much after the ground-truth rows (plus their own jitter)."""
    gt_node_spacing_m: float = 8.0


@dataclass(frozen=True)
class OdometryNoiseConfig:
    """Odometry error model: systematic parts (not in the stated covariance) and white noise (in it).

    The white noise of the increment ending at row k is ξ ~ N(0, Q_k) applied on the right of the
    (biased) true increment, so Q_k is on the end pose's body axes. Variances grow linearly with the
    distance and the angle of the step (so the stated uncertainty of a path grows with √distance):
    σ²_forward = a²·|dx| + floor², σ²_lateral = b²·|dx| + floor², σ²_θ = c²·|dθ| + d²·|dx| + floor²,
    with correlation ρ between lateral and θ.
    """

    forward_sigma_m_per_sqrt_m: float = 0.05
    lateral_sigma_m_per_sqrt_m: float = 0.03
    heading_sigma_rad_per_sqrt_rad: float = 0.02
    heading_sigma_rad_per_sqrt_m: float = 0.003
    floor_sigma_m: float = 1e-4
    floor_sigma_rad: float = 1e-4
    lateral_heading_correlation: float = 0.5
    white: bool = True
    scale_bias_sigma: float = 0.01
    """Per-session scale error of the wheel odometry, 1σ (fraction of distance)."""
    turn_scale_bias_sigma: float = 0.003
    """Per-session scale error of the turn rate, 1σ (NCLT integrates a fibre-optic gyro: small)."""
    heading_drift_sigma_rad_s: float = 2e-4
    """Per-session gyro bias, 1σ (0.0002 rad/s ≈ 0.7°/min)."""
    heading_drift_walk_rad_s_sqrt_s: float = 1e-5
    """Random walk of the gyro bias."""
    slips_per_min: float = 0.5
    slip_duration_s: tuple[float, float] = (0.3, 1.5)
    slip_lateral_m_s: float = 0.08
    slip_heading_rad_s: float = 0.05
    systematic: bool = True
    """Switch for scale bias, heading drift and slips together."""


@dataclass(frozen=True)
class RegressorSimConfig:
    """The simulated pose regressor: errors with the structure real pose regressors show.

    Base sigmas are on the body axes (along-track, cross-track, heading) and rotated into world axes at
    the true heading; the stated covariance on ordinary frames is the marginal covariance of the error.
    """

    along_sigma_m: float = 3.0
    cross_sigma_m: float = 1.5
    heading_sigma_rad: float = 0.08
    cross_heading_correlation: float = 0.5
    place_dependent: bool = True
    """Scale the base sigmas with the distance to the nearest facade (1× near, up to 2.5× far)."""
    correlated: bool = True
    correlated_fraction: float = 0.6
    """Share of the error variance that is an AR(1) process along the route (not white)."""
    correlation_time_s: float = 6.0
    heavy_tails: bool = True
    tail_dof: float = 4.0
    """Degrees of freedom of the Student-t scale mixture."""
    aliasing: bool = True
    alias_enter_probability: float = 0.35
    alias_stay_probability: float = 0.85
    featureless: bool = True
    featureless_enter_probability: float = 0.5
    featureless_stay_probability: float = 0.8
    featureless_gross_radius_m: float = 35.0
    featureless_heading_error_rad: float = 1.5
    featureless_covariance_scale: float = 2.0
    """Factor on the sigmas that the regressor states in featureless areas (still over-confident)."""
    position_only: bool = False
    look_alike_runs: bool = False
    """Runs in which the regressor confidently reports a look-alike place far away, moving with the robot
    (the true trajectory mapped by one rigid transform per run), with no kidnap happening — what a trained
    regressor does (docs/synthetic.md). Off by default: existing sessions stay unchanged."""
    look_alike_run_gap_s: float = 120.0
    """Mean time from the end of a run to the start of the next (exponential)."""
    look_alike_run_duration_s: tuple[float, float] = (15.0, 40.0)
    """Range of a run's length (uniform)."""
    look_alike_run_offset_m: tuple[float, float] = (40.0, 120.0)
    """Range of the distance from the true position to the reported one, at every frame of a run."""
    look_alike_run_rotation_rad: float = 3.141592653589793
    """Largest rotation of a run's rigid transform (uniform in ±this): look-alike streets need not be
    parallel."""
    look_alike_run_sigma_m: float = 2.0
    """Position σ stated for the wrong place (isotropic, world axes); its errors match it."""
    look_alike_run_heading_sigma_rad: float = 0.05
    look_alike_run_modes: bool = True
    """Each frame of a run carries the true place as a secondary mode (``Measurements.modes``: mode 0 the
    look-alike place, mode 1 the frame's ordinary measurement); False: the single-mode variant (the run's
    frames are single Gaussians at the look-alike place)."""
    look_alike_true_weight_beta: tuple[float, float] = (2.0, 5.0)
    """Beta(a, b) of the secondary (true-place) mode's weight w₁, drawn per frame (mean a / (a + b));
    clipped to [0.01, (1 − null) / 2 − 0.001] so that the wrong place stays mode 0."""
    look_alike_null_weight: float = 0.05
    """Weight left to the null component: w₀ = 1 − null − w₁."""
    look_alike_event_margin_s: float = 5.0
    """A run keeps at least this far from every teleport of the session (no kidnap during a run)."""


@dataclass(frozen=True)
class KidnapConfig:
    """Teleports: ground truth jumps elsewhere while odometry reports no motion."""

    count: int = 0
    featureless_fraction: float = 0.5
    """Share of teleports that land in the open featureless field (kind ``teleport-featureless``)."""
    min_distance_m: float = 60.0
    stationary_s: float = 3.0
    """The robot stands still this long before and after being carried."""


@dataclass(frozen=True)
class ConditionsConfig:
    """Per-session appearance changes."""

    pedestrians: int = 25
    vehicles: int = 6
    overcast_probability: float = 0.4


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic root."""

    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    odometry: OdometryNoiseConfig = field(default_factory=OdometryNoiseConfig)
    regressor: RegressorSimConfig = field(default_factory=RegressorSimConfig)
    kidnap: KidnapConfig = field(default_factory=KidnapConfig)
    conditions: ConditionsConfig = field(default_factory=ConditionsConfig)
    dates: tuple[str, ...] = ()
    """Session names; empty: the first NCLT dates."""
    test_dates: tuple[str, ...] = ()
    """Which dates are the test split; empty: the last one."""
    measurements: bool = True
    """Simulate measurements_<date>.csv for each session."""


def white_regressor(config: RegressorSimConfig) -> RegressorSimConfig:
    """The same simulator with every non-white error source switched off."""
    return replace(
        config,
        correlated=False,
        heavy_tails=False,
        aliasing=False,
        featureless=False,
        look_alike_runs=False,
    )


def white_odometry(config: OdometryNoiseConfig) -> OdometryNoiseConfig:
    """The same odometry model without scale bias, heading drift or slips."""
    return replace(config, systematic=False)
