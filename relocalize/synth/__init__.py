"""The synthetic NCLT-style world: campus, ray-cast camera, sessions, odometry and regressor simulators.

Typical use::

    from relocalize.synth import SynthConfig, make_world, make_session, simulate_measurements

    world = make_world(SynthConfig().world, seed=0)
    session = make_session(world, "2012-01-08", SynthConfig(), seed=0)

or write a whole root in the NCLT layout with :func:`write_synthetic_root` (``relocalize synth ROOT``).
"""

from relocalize.synth.config import (
    CameraConfig,
    ConditionsConfig,
    KidnapConfig,
    OdometryNoiseConfig,
    RegressorSimConfig,
    RouteConfig,
    SynthConfig,
    WorldConfig,
    white_odometry,
    white_regressor,
)
from relocalize.synth.regressor_sim import simulate_measurements, stated_covariance
from relocalize.synth.render import Conditions, Renderer, camera_azimuth_rad
from relocalize.synth.session import (
    NCLT_DATES,
    make_session,
    session_conditions,
    session_dates,
    split_dates,
    write_synthetic_root,
)
from relocalize.synth.world import REGION_NAMES, World, make_world

__all__ = [
    "NCLT_DATES",
    "REGION_NAMES",
    "CameraConfig",
    "Conditions",
    "ConditionsConfig",
    "KidnapConfig",
    "OdometryNoiseConfig",
    "RegressorSimConfig",
    "Renderer",
    "RouteConfig",
    "SynthConfig",
    "World",
    "WorldConfig",
    "camera_azimuth_rad",
    "make_session",
    "make_world",
    "session_conditions",
    "session_dates",
    "simulate_measurements",
    "split_dates",
    "stated_covariance",
    "white_odometry",
    "white_regressor",
    "write_synthetic_root",
]
