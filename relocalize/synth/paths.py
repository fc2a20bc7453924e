"""The campus's path network: the road grid with random edges removed (still connected, no dead ends)
and walkways across the open field, meeting at its centre."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from relocalize.synth.config import WorldConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def path_network(
    rng: np.random.Generator,
    config: WorldConfig,
    rows: int,
    cols: int,
    bx: float,
    by: float,
    field: tuple[int, int, int, int] | None,
) -> tuple[FloatArray, IntArray, BoolArray]:
    """Road grid with random edges removed (connected, no dead ends) and walkways across the field.

    Args:
        rng: the world's generator (edges are removed in the order of one permutation drawn from it).
        config: the world configuration (``removed_edge_fraction``).
        rows, cols: blocks of the grid; bx, by: a block's size (m) along x and y.
        field: (first row, first column, rows, columns) of blocks of the open field, or None.

    Returns:
        (P, 2) nodes (m), (E, 2) edges as node indices, (E,) True for the walkways across the field.
    """

    def nid(i: int, j: int) -> int:
        return i * (cols + 1) + j

    nodes = np.array([(i * bx, j * by) for i in range(rows + 1) for j in range(cols + 1)], dtype=np.float64)
    interior: set[int] = set()
    if field is not None:
        fi, fj, fr, fc = field
        interior = {nid(i, j) for i in range(fi + 1, fi + fr) for j in range(fj + 1, fj + fc)}
    edges: list[tuple[int, int]] = []
    for i in range(rows + 1):
        for j in range(cols + 1):
            for di, dj in ((0, 1), (1, 0)):
                ii, jj = i + di, j + dj
                if ii > rows or jj > cols:
                    continue
                a, b = nid(i, j), nid(ii, jj)
                if a in interior or b in interior:
                    continue
                if field is not None:
                    fi, fj, fr, fc = field
                    mid = ((i + ii) / 2.0, (j + jj) / 2.0)
                    if fi < mid[0] < fi + fr and fj < mid[1] < fj + fc:
                        continue
                edges.append((a, b))
    walk: list[tuple[int, int]] = []
    if field is not None:
        fi, fj, fr, fc = field
        centre = np.array([(fi + fr / 2.0) * bx, (fj + fc / 2.0) * by])
        nodes = np.vstack([nodes, centre])
        c = nodes.shape[0] - 1
        walk = [(nid(fi, fj), c), (c, nid(fi + fr, fj + fc)), (nid(fi, fj + fc), c), (c, nid(fi + fr, fj))]
    protected = set(walk)
    n_remove = round(config.removed_edge_fraction * len(edges))
    candidates = [edges[int(k)] for k in rng.permutation(len(edges))]
    for e in candidates:
        if n_remove <= 0:
            break
        trial = [x for x in edges if x != e] + walk
        if _connected_without_dead_ends(nodes.shape[0], trial, interior):
            edges = [x for x in edges if x != e]
            n_remove -= 1
    all_edges = edges + walk
    used = sorted({n for e in all_edges for n in e})
    remap = {n: k for k, n in enumerate(used)}
    out_edges = np.array([(remap[a], remap[b]) for a, b in all_edges], dtype=np.int64)
    walkway = np.array([e in protected for e in all_edges], dtype=bool)
    return nodes[used], out_edges, walkway


def _connected_without_dead_ends(n: int, edges: list[tuple[int, int]], skip: set[int]) -> bool:
    """Whether every node has two edges or more and every node of ``range(n)`` but ``skip`` is reached."""
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    if any(len(v) < 2 for v in adj.values()):
        return False
    start = next(iter(adj))
    seen = {start}
    stack = [start]
    while stack:
        u = stack.pop()
        for w in adj[u]:
            if w not in seen:
                seen.add(w)
                stack.append(w)
    expected = {k for k in range(n) if k not in skip}
    return seen >= expected or seen == set(adj)
