"""Waypoint graph: shortest paths against brute force, collision-free paths on sapience."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopsar.generate import GeneratorConfig, generate_scenario
from coopsar.geometry import Boxes, clearance
from coopsar.graph import WaypointGraph


def reference_distances(graph: WaypointGraph) -> np.ndarray:
    """All-pairs shortest paths by plain Floyd-Warshall over the edge list (independent of scipy)."""
    n = len(graph.ids)
    d = [[0.0 if i == j else float("inf") for j in range(n)] for i in range(n)]
    for e in graph.edges:
        i, j = graph.index[e.a], graph.index[e.b]
        d[i][j] = d[j][i] = min(d[i][j], e.length)
    for k in range(n):
        for i in range(n):
            for j in range(n):
                if d[i][k] + d[k][j] < d[i][j]:
                    d[i][j] = d[i][k] + d[k][j]
    return np.array(d)


def sampled_min_clearance(p: np.ndarray, q: np.ndarray, boxes: Boxes, step: float = 0.01) -> float:
    n = max(2, int(np.linalg.norm(q - p) / step) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(clearance(p + t * (q - p), boxes).min())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.integers(4, 6))
def test_shortest_paths_match_floyd_warshall(seed: int, n_tasks: int) -> None:
    s = generate_scenario(seed, GeneratorConfig(n_uavs=2, n_tasks=n_tasks, n_walls=1, n_obstacles=2))
    g = WaypointGraph(s)
    assert np.allclose(g.dist, reference_distances(g))
    for a, b in itertools.combinations(g.ids, 2):
        path = g.path(a, b)
        assert path[0] == a and path[-1] == b
        assert np.isclose(g.path_length(path), g.distance(a, b))
        assert all(g.has_edge(u, v) for u, v in itertools.pairwise(path))


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000))
def test_edges_agree_with_sampled_clearance(seed: int) -> None:
    s = generate_scenario(seed, GeneratorConfig(n_uavs=2, n_tasks=6))
    g = WaypointGraph(s)
    for a, b in itertools.combinations(g.ids, 2):
        c = sampled_min_clearance(g.position(a), g.position(b), g.boxes)
        if c > g.clearance + 1e-3:
            assert g.has_edge(a, b), (a, b, c)
        elif c < g.clearance - 1e-3:
            assert not g.has_edge(a, b), (a, b, c)


def test_sapience_every_task_pair_has_a_collision_free_path(sapience) -> None:
    g = WaypointGraph(sapience)
    radius = max(u.radius for u in sapience.uavs)
    stops = g.of_kind("task") + g.of_kind("home") + g.of_kind("delivery")
    for a, b in itertools.permutations(stops, 2):
        path = g.path(a, b)
        assert np.isfinite(g.distance(a, b))
        for u, v in itertools.pairwise(path):
            assert sampled_min_clearance(g.position(u), g.position(v), g.boxes) > radius, (a, b, u, v)


def test_blocked_move_expands_through_intermediate_nodes(sapience) -> None:
    g = WaypointGraph(sapience)
    assert not g.has_edge("T7", "T10")  # the free-standing wall is between them
    path = g.path("T7", "T10")
    assert len(path) > 2
    assert g.distance("T7", "T10") > np.linalg.norm(g.position("T7") - g.position("T10"))


def test_home_nodes(sapience) -> None:
    g = WaypointGraph(sapience)
    assert g.home_node("uav1") == "H1" and g.home_node("uav2") == "H2"
