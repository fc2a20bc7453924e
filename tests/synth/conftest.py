"""Small synthetic worlds and sessions shared by the synth tests (made once per module)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from relocalize.synth.config import CameraConfig, RouteConfig, SynthConfig, WorldConfig
from relocalize.synth.world import World, make_world

SMALL_WORLD = WorldConfig(
    extent_x_m=112.5, extent_y_m=187.5, field_blocks=(2, 2), alias_pairs=1, alias_group_blocks=(1, 2)
)
SMALL = SynthConfig(
    world=SMALL_WORLD,
    camera=CameraConfig(height_px=16, width_px=64),
    # random-walk routes stay near the common start, so short sessions overlap (place test, region counts)
    route=RouteConfig(duration_s=60.0, planner="walk"),
)


def small_config(**route: float) -> SynthConfig:
    """SMALL with route fields replaced."""
    return replace(SMALL, route=replace(SMALL.route, **route))


@pytest.fixture(scope="session")
def small_world() -> World:
    return make_world(SMALL_WORLD, seed=0)
