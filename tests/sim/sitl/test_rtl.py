"""The RTL route planner on the shipped sapience scenario: straight where clear, else the graph."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.geometry import segment_clear
from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, shipped_scenario
from sim.sitl.rtl import ReturnPlanner

SCENARIO = load_scenario(shipped_scenario("sapience"))
GRAPH = WaypointGraph(SCENARIO)
HOME = np.array([0.0, 0.0, 0.0])
PLANNER = ReturnPlanner(GRAPH, "uav1", HOME, radius=0.4)


def _clear(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(segment_clear(a[None, :], b[None, :], GRAPH.boxes, 0.4)[0])


def _check_route(start: np.ndarray, route: list[np.ndarray]) -> None:
    pts = [start, *route]
    for a, b in itertools.pairwise(pts):
        assert _clear(a, b), f"segment {a} -> {b} is not clear"
    assert np.allclose(route[-1][:2], HOME[:2])
    assert route[-1][2] >= HOME[2] + 0.5 - 1e-9


def test_straight_home_where_clear() -> None:
    start = np.array([1.2, 0.15, 1.0])  # W1, in the home corridor
    route = PLANNER.plan(start)
    assert route is not None and len(route) == 1
    _check_route(start, route)
    assert route[0][2] == pytest.approx(1.0)  # keeps its altitude


def test_low_start_climbs_first() -> None:
    start = np.array([1.2, 0.15, 0.2])
    route = PLANNER.plan(start)
    assert route is not None and len(route) == 2 and route[0][2] == pytest.approx(0.5)
    _check_route(start, route)


def test_blocked_line_follows_the_graph() -> None:
    start = np.array(SCENARIO.node("T8").position)  # behind walls from home
    assert not _clear(start, np.array([0.0, 0.0, start[2]]))
    route = PLANNER.plan(start)
    assert route is not None and len(route) >= 3
    _check_route(start, route)
    assert np.allclose(route[-2], SCENARIO.node("H1").position)  # over the home node, then home


def test_no_route_from_inside_a_wall() -> None:
    box = SCENARIO.arena.boxes[0]
    inside = (np.array(box.min) + np.array(box.max)) / 2.0
    assert PLANNER.plan(inside) is None


@settings(max_examples=40, deadline=None)
@given(st.sampled_from([n.id for n in SCENARIO.graph.nodes]), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_every_route_from_near_a_node_is_clear(node: str, dx: float, dy: float) -> None:
    start = np.array(SCENARIO.node(node).position) + np.array([dx, dy, 0.0])
    route = PLANNER.plan(start)
    if route is not None:
        _check_route(start, route)
