"""The campus: determinism, place queries, look-alike twins, the path network and the ground raster."""

from __future__ import annotations

import itertools

import numpy as np

from relocalize.synth.config import WorldConfig
from relocalize.synth.ground import GROUND_GRASS, GROUND_ROAD, copy_block_ground
from relocalize.synth.paths import path_network
from relocalize.synth.world import ALIASED, FEATURELESS, ORDINARY, World, make_world
from tests.synth.conftest import SMALL_WORLD


def test_same_seed_same_world_and_different_seeds_differ() -> None:
    a, b, c = make_world(SMALL_WORLD, 3), make_world(SMALL_WORLD, 3), make_world(SMALL_WORLD, 4)
    for name in ("facade_start", "facade_height", "atlas", "object_xy", "nodes", "ground_class"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(
        a.atlas[: min(a.atlas.shape[0], c.atlas.shape[0])], c.atlas[: min(a.atlas.shape[0], c.atlas.shape[0])]
    )


def test_default_world_size_and_regions() -> None:
    w = make_world(WorldConfig(), 0)
    assert w.extent == (150.0, 300.0)
    assert len(w.buildings) > 20 and w.object_xy.shape[0] > 50
    labels = w.region_labels(w.path_points(2.0))
    counts = np.bincount(labels, minlength=3)
    assert counts[ORDINARY] > 0 and counts[FEATURELESS] > 0 and counts[ALIASED] > 0


def test_every_look_alike_facade_has_an_identical_twin(small_world: World) -> None:
    w = small_world
    idx = np.flatnonzero(w.facade_alias)
    assert idx.size > 0
    for i in idx:
        target = w.facade_start[i] + w.facade_alias_offset[i]
        j = int(np.argmin(np.linalg.norm(w.facade_start - target, axis=1)))
        assert np.allclose(w.facade_start[j], target)
        assert np.allclose(w.facade_vector[j], w.facade_vector[i])
        assert w.texture_offset[j] == w.texture_offset[i] and w.facade_height[j] == w.facade_height[i]
        assert np.linalg.norm(w.facade_alias_offset[i]) > 50.0


def test_place_queries(small_world: World) -> None:
    w = small_world
    pts = w.path_points(2.0)
    feat = w.is_featureless(pts)
    d, _ = w.facade_distance(pts)
    assert np.all(d[feat] > w.config.featureless_distance_m)
    aliased = w.is_aliased(pts)
    assert np.any(aliased) and not np.any(aliased & feat)
    off = w.alias_offset(pts)
    assert np.all(off[~aliased] == 0.0) and np.all(np.linalg.norm(off[aliased], axis=1) > 50.0)
    # at the twin place the same look-alike facades stand at the same distances
    alias = w.facade_alias
    here = np.linalg.norm(pts[aliased][:, None] - w.facade_start[alias][None], axis=-1).min(1)
    there = np.linalg.norm(
        pts[aliased][:, None] + off[aliased][:, None] - w.facade_start[alias][None], axis=-1
    )
    assert np.allclose(there.min(1), here)


def test_free_positions_and_nearest_path_point(small_world: World) -> None:
    w = small_world
    rng = np.random.default_rng(0)
    free = w.random_free_positions(rng, 200)
    assert free.shape == (200, 2) and not np.any(w.inside_building(free))
    on_path = w.path_points(3.0)
    proj, edge, frac = w.nearest_path_point(on_path)
    assert np.allclose(proj, on_path, atol=1e-9)
    assert np.all((frac >= 0) & (frac <= 1)) and edge.max() < w.edges.shape[0]
    proj_free, _, _ = w.nearest_path_point(free)
    nearest_sample = np.linalg.norm(free[:, None] - on_path[None], axis=-1).min(1)
    assert np.all(np.linalg.norm(proj_free - free, axis=1) <= nearest_sample + 1e-9)


def test_goal_routes_cross_the_campus_and_walks_stay_near_home() -> None:
    from relocalize.synth.routes import plan_goal_route, plan_route

    w = make_world(WorldConfig(), 0)
    far = []
    for planner in (plan_goal_route, plan_route):
        r = planner(w, np.random.default_rng(1), w.home_node, 700.0)
        assert all(
            {int(a), int(b)} in [{int(x), int(y)} for x, y in w.edges] for a, b in itertools.pairwise(r)
        )
        far.append(np.max(np.linalg.norm(w.nodes[r] - w.nodes[w.home_node], axis=1)))
    assert far[0] > 200.0 and far[0] > far[1]


def test_the_path_network_is_connected_without_dead_ends_and_crosses_the_field() -> None:
    rows, cols, bx, by = 4, 8, 37.5, 37.5
    field = (1, 2, 2, 3)  # blocks (1..2, 2..4): one interior node row, two interior node columns
    nodes, edges, walkway = path_network(np.random.default_rng(5), WorldConfig(), rows, cols, bx, by, field)
    degree = np.bincount(edges.ravel(), minlength=nodes.shape[0])
    assert degree.min() >= 2  # no dead ends, and no node left without an edge
    reached, stack = {0}, [0]
    while stack:
        u = stack.pop()
        for a, b in edges[(edges[:, 0] == u) | (edges[:, 1] == u)]:
            for w in (int(a), int(b)):
                if w not in reached:
                    reached.add(w)
                    stack.append(w)
    assert reached == set(range(nodes.shape[0]))
    # Four walkways from the field's corners meet at its centre; no road crosses the field.
    assert int(walkway.sum()) == 4
    centre = np.array([(1 + 2 / 2) * bx, (2 + 3 / 2) * by])
    meets = [int(n) for n in np.flatnonzero(np.all(np.isclose(nodes, centre), axis=1))]
    assert len(meets) == 1 and np.all(np.any(edges[walkway] == meets[0], axis=1))
    mid = 0.5 * (nodes[edges[~walkway, 0]] + nodes[edges[~walkway, 1]])
    inside = (mid[:, 0] > bx) & (mid[:, 0] < 3 * bx) & (mid[:, 1] > 2 * by) & (mid[:, 1] < 5 * by)
    assert not np.any(inside)
    # The grid's 76 roads less the 7 inside the field, 12 % of those removed; the two interior nodes gone.
    assert edges.shape[0] - 4 == 69 - round(0.12 * 69)
    assert nodes.shape[0] == 5 * 9 - 2 + 1


def test_a_look_alike_block_gets_the_ground_of_its_source_block() -> None:
    res = 0.5
    gclass = np.full((8, 12), GROUND_GRASS, dtype=np.uint8)
    gclass[1, 1] = GROUND_ROAD
    gnoise = np.arange(96, dtype=np.float32).reshape(8, 12)
    before = gnoise.copy()
    copy_block_ground(gclass, gnoise, {(1, 2): (0, 0)}, (2.0, 2.0), res)  # blocks of 4 × 4 cells
    assert gclass[5, 9] == GROUND_ROAD and np.array_equal(gnoise[4:8, 8:12], before[0:4, 0:4])
    assert np.array_equal(gnoise[:, :8], before[:, :8])  # the other blocks unchanged
