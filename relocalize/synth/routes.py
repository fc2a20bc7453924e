"""Routes over the path network and a Segway-like drive along them.

A route is a walk over the path network's nodes that prefers edges it has not used yet (so a session
makes loops rather than shuttling), offset a little to the right of the centre line. The drive follows
the route's waypoints with a unicycle controller at 100 Hz: speed an Ornstein–Uhlenbeck process clipped to
the configured range, acceleration-limited, occasional stops, and a stop-and-turn-in-place whenever the
heading error is large (corners of the grid, U-turns).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError
from relocalize.geometry import wrap_angle
from relocalize.synth.config import RouteConfig
from relocalize.synth.world import World

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _adjacency(world: World) -> dict[int, list[tuple[int, int]]]:
    adj: dict[int, list[tuple[int, int]]] = {}
    for e, (a, b) in enumerate(world.edges):
        adj.setdefault(int(a), []).append((int(b), e))
        adj.setdefault(int(b), []).append((int(a), e))
    return adj


def plan_route(
    world: World, rng: np.random.Generator, start_node: int, length_m: float, first_node: int | None = None
) -> IntArray:
    """A walk over the network of at least ``length_m`` metres.

    Args:
        world: the campus.
        rng: generator.
        start_node: where the walk starts.
        length_m: minimum length of the walk.
        first_node: if given, the walk's second node (e.g. the end of the edge a teleport landed on).

    Returns:
        (K,) node indices, consecutive ones joined by an edge.
    """
    adj = _adjacency(world)
    if start_node not in adj:
        raise ConfigError(f"route: node {start_node} is not on the path network")
    used = np.zeros(world.edges.shape[0], dtype=np.int64)
    route = [start_node]
    prev = -1
    total = 0.0
    if first_node is not None:
        route.append(first_node)
        total += float(np.linalg.norm(world.nodes[first_node] - world.nodes[start_node]))
        prev, start_node = start_node, first_node
    node = start_node
    while total < length_m:
        options = [(m, e) for m, e in adj[node] if m != prev] or adj[node]
        weights = np.array([1.0 / (1.0 + 4.0 * used[e]) for _, e in options])
        m, e = options[int(rng.choice(len(options), p=weights / weights.sum()))]
        used[e] += 1
        total += float(np.linalg.norm(world.nodes[m] - world.nodes[node]))
        route.append(m)
        prev, node = node, m
    return np.array(route, dtype=np.int64)


def plan_goal_route(
    world: World, rng: np.random.Generator, start_node: int, length_m: float, first_node: int | None = None
) -> IntArray:
    """A route of at least ``length_m`` metres through random goals spread over the campus.

    Repeatedly picks a goal node (more likely the farther it is) and goes there by the shortest path,
    with used edges made three times as long, so sessions cross the campus, make loops and vary their
    direction. ``first_node``, if given, is the route's second node.
    """
    import heapq

    adj = _adjacency(world)
    if start_node not in adj:
        raise ConfigError(f"route: node {start_node} is not on the path network")
    length = np.linalg.norm(world.nodes[world.edges[:, 1]] - world.nodes[world.edges[:, 0]], axis=1)
    used = np.zeros(world.edges.shape[0])
    route = [start_node]
    total = 0.0
    node = start_node
    if first_node is not None:
        route.append(first_node)
        total += float(np.linalg.norm(world.nodes[first_node] - world.nodes[start_node]))
        node = first_node
    nodes = np.array(sorted(adj))
    while total < length_m:
        far = np.linalg.norm(world.nodes[nodes] - world.nodes[node], axis=1)
        goal = int(nodes[rng.choice(nodes.size, p=far / far.sum())]) if far.sum() > 0 else node
        dist = {node: 0.0}
        prev: dict[int, tuple[int, int]] = {}
        heap = [(0.0, node)]
        while heap:
            d, u = heapq.heappop(heap)
            if u == goal:
                break
            if d > dist.get(u, np.inf):
                continue
            for m, e in adj[u]:
                nd = d + float(length[e]) * (1.0 + 2.0 * used[e])
                if nd < dist.get(m, np.inf):
                    dist[m] = nd
                    prev[m] = (u, e)
                    heapq.heappush(heap, (nd, m))
        path: list[int] = []
        u = goal
        while u != node:
            p, e = prev[u]
            used[e] += 1
            total += float(length[e])
            path.append(u)
            u = p
        route.extend(reversed(path))
        node = goal
    return np.array(route, dtype=np.int64)


def route_waypoints(points: FloatArray, lateral_offset_m: float) -> FloatArray:
    """Waypoints offset ``lateral_offset_m`` to the right of the polyline (right = heading + π/2).

    Args:
        points: (K, 2) polyline.
        lateral_offset_m: offset, positive to the right of the direction of travel.

    Returns:
        (K, 2) waypoints.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] < 2 or lateral_offset_m == 0.0:
        return p.copy()
    seg = np.diff(p, axis=0)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    right = np.column_stack([-seg[:, 1], seg[:, 0]])
    normal = np.vstack([right[:1], right[:-1] + right[1:], right[-1:]])
    norm = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(norm > 0.3, normal / np.maximum(norm, 1e-9), np.vstack([right[:1], right]))
    return p + lateral_offset_m * normal


def drive(
    waypoints: FloatArray,
    start_pose: FloatArray,
    duration_s: float,
    config: RouteConfig,
    rng: np.random.Generator,
    stop_at_end_s: float = 0.0,
) -> FloatArray:
    """Drive along the waypoints for ``duration_s`` seconds at ``config.gt_rate_hz``.

    Args:
        waypoints: (K, 2) targets, visited in order (the robot stops at the last one).
        start_pose: (3,) initial world_T_body.
        duration_s: how long to drive.
        config: speed profile.
        rng: generator (speed noise, stops).
        stop_at_end_s: brake to a standstill this long before the end (and stay there).

    Returns:
        (T, 3) poses at t = k / gt_rate_hz, k = 0 … T − 1, T = round(duration_s · rate).
    """
    dt = 1.0 / config.gt_rate_hz
    steps = max(round(duration_s * config.gt_rate_hz), 1)
    vmin, vmax = config.speed_m_s
    mean = config.mean_speed_m_s
    sigma = 0.5 * (vmax - vmin)
    phi = math.exp(-dt / config.speed_correlation_s)
    ou_noise = rng.standard_normal(steps) * sigma * math.sqrt(1.0 - phi * phi)
    stop_p = config.stops_per_min / 60.0 * dt
    stop_draw = rng.random(steps)
    stop_len = rng.uniform(*config.stop_duration_s, size=steps)
    out = np.empty((steps, 3))
    x, y, th = (float(v) for v in start_pose)
    v = 0.0
    ou = 0.0
    target = 0
    stop_until = -1.0
    spinning = False
    wp = np.asarray(waypoints, dtype=np.float64)
    acc = config.acceleration_m_s2 * dt
    wmax = config.turn_rate_rad_s
    for k in range(steps):
        out[k] = (x, y, th)
        t = k * dt
        ou = phi * ou + ou_noise[k]
        v_des = min(max(mean + ou, vmin), vmax)
        while (
            target < wp.shape[0]
            and math.hypot(wp[target, 0] - x, wp[target, 1] - y) < config.waypoint_radius_m
        ):
            target += 1
        if t >= stop_until and stop_draw[k] < stop_p:
            stop_until = t + float(stop_len[k])
        omega = 0.0
        if target >= wp.shape[0] or t < stop_until or t >= duration_s - stop_at_end_s:
            v_target = 0.0
        else:
            err = math.atan2(wp[target, 1] - y, wp[target, 0] - x) - th
            err = math.atan2(math.sin(err), math.cos(err))
            if abs(err) > config.turn_in_place_rad:
                spinning = True
            if spinning and abs(err) < 0.05:
                spinning = False
            if spinning:
                v_target = 0.0
                if v < 0.05:
                    omega = math.copysign(min(wmax, 2.0 * abs(err) + 0.05), err)
            else:
                v_target = v_des * max(math.cos(err), 0.2)
                omega = max(-wmax, min(wmax, 1.5 * err))
        v += max(-acc, min(acc, v_target - v))
        half = th + 0.5 * omega * dt
        x += v * dt * math.cos(half)
        y += v * dt * math.sin(half)
        th = math.atan2(math.sin(th + omega * dt), math.cos(th + omega * dt))
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def travelled_distance(poses: FloatArray, jumps: list[int] | None = None) -> FloatArray:
    """(T,) cumulative distance along the poses (metres), 0 at the first; rows in ``jumps`` (the first
    row after a teleport) add nothing."""
    step = np.linalg.norm(np.diff(np.asarray(poses)[:, :2], axis=0), axis=1)
    for j in jumps or ():
        step[j - 1] = 0.0
    return np.concatenate([[0.0], np.cumsum(step)])
