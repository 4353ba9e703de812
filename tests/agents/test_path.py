"""Path following geometry: node reach radii, the stop distance before sharp turns, the pursuit aim point."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.path import FollowConfig, PathFollower, Waypoint


def wp(node: str, x: float, y: float, z: float = 1.0) -> Waypoint:
    return Waypoint(node, (x, y, z))


L_PATH = [wp("A", 0, 0), wp("B", 3, 0), wp("C", 6, 0), wp("D", 6, 3)]


def test_intermediate_nodes_are_passed_wider_than_the_goal() -> None:
    f = PathFollower(L_PATH, FollowConfig(goal_radius=0.2, pass_radius=0.5))
    assert f.target.node == "B"
    assert [w.node for w in f.update((2.6, 0.1, 1.0))] == ["B"]
    assert [w.node for w in f.update((5.6, 0.0, 1.0))] == ["C"]
    assert f.update((6.0, 2.7, 1.0)) == [] and not f.done  # 0.3 m from the goal: not yet
    assert [w.node for w in f.update((6.05, 2.9, 1.0))] == ["D"] and f.done


def test_altitude_must_match_to_reach() -> None:
    f = PathFollower([wp("A", 0, 0), wp("B", 1, 0, 2.0)])
    assert f.update((1.0, 0.0, 1.0)) == []
    assert [w.node for w in f.update((1.0, 0.0, 1.9))] == ["B"]


def test_a_uav_held_up_by_the_ledge_rule_reaches_a_node_below_it_within_the_given_tolerance() -> None:
    """The demo's UAV hovered 0.27-0.3 m over its node (z_tolerance 0.25) for 75 s, never reaching it."""
    f = PathFollower([wp("A", 0, 0), wp("B", 1, 0, 1.0)])
    assert f.update((1.0, 0.0, 1.3)) == []  # too high without the allowance
    assert f.update((1.0, 0.0, 1.6), above_tolerance=0.5) == []  # beyond it
    assert f.update((1.0, 0.0, 0.7), above_tolerance=0.5) == []  # below the node: z_tolerance still rules
    assert [w.node for w in f.update((1.0, 0.0, 1.3), above_tolerance=0.5)] == ["B"] and f.done


def test_stop_distance_runs_through_straight_nodes_and_stops_before_turns() -> None:
    f = PathFollower(L_PATH)
    assert f.stop_distance((1.0, 0.0, 1.0)) == pytest.approx(5.0)  # B is straight on: to C, where it turns
    f.update((3.0, 0.0, 1.0))
    assert f.stop_distance((4.0, 0.0, 1.0)) == pytest.approx(2.0)


def test_fly_through_passes_the_final_node_wide_and_keeps_moving() -> None:
    stop = PathFollower(L_PATH, FollowConfig(goal_radius=0.2, pass_radius=0.5))
    through = PathFollower(L_PATH, FollowConfig(goal_radius=0.2, pass_radius=0.5), fly_through=True)
    for f in (stop, through):
        f.update((3.0, 0.0, 1.0))
        f.update((6.0, 0.0, 1.0))
    assert through.stop_distance((6.0, 1.0, 1.0)) == pytest.approx(stop.stop_distance((6.0, 1.0, 1.0)) + 0.5)
    assert stop.update((6.0, 2.6, 1.0)) == [] and not stop.done
    assert [w.node for w in through.update((6.0, 2.6, 1.0))] == ["D"] and through.done
    # Before a sharp turn on the way, a fly-through path still stops: the carry is for the end only.
    first = PathFollower(L_PATH, fly_through=True)
    assert first.stop_distance((1.0, 0.0, 1.0)) == pytest.approx(5.0)


def test_carrot_pulls_back_onto_the_edge() -> None:
    f = PathFollower(L_PATH)
    aim = f.carrot((1.0, -0.4, 1.0), lookahead=1.0)
    assert aim == pytest.approx((2.0, 0.0, 1.0))  # on the edge, ahead of the projection
    assert f.carrot((2.8, 0.2, 1.0), lookahead=1.0) == pytest.approx((3.0, 0.0, 1.0))  # never past the node


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.1, 3.0), st.floats(0.5, 10), st.floats(-3, 3), st.floats(-3, 3))
def test_carrot_lies_on_the_current_edge(px: float, py: float, look: float, bx: float, by: float, z: float) -> None:
    f = PathFollower([wp("A", 0, 0, 1.0), wp("B", bx, by, 1.0 + z)])
    aim = f.carrot((px, py, 1.0), lookahead=look)
    a, b = np.array([0, 0, 1.0]), np.array([bx, by, 1.0 + z])
    t = np.dot(aim - a, b - a) / np.dot(b - a, b - a)
    assert -1e-9 <= t <= 1 + 1e-9
    assert np.linalg.norm(a + t * (b - a) - aim) < 1e-6


def test_empty_path_is_refused() -> None:
    with pytest.raises(ValueError, match="at least one point"):
        PathFollower([])


def test_edge_height_is_the_edge_at_the_uavs_projection() -> None:
    f = PathFollower([wp("A", 0, 0, 1.0), wp("B", 4, 0, 2.0)])
    e = f.edge_at((1.0, 0.7, 1.9))  # a quarter along, off the edge sideways and above it
    assert e.z == pytest.approx(1.25) and e.grade == pytest.approx(0.25)
    assert np.allclose(e.direction, [1.0, 0.0])
    assert f.edge_at((-2.0, 0.0, 1.0)).z == pytest.approx(1.0)  # before the edge: its start
    assert f.edge_at((9.0, 0.0, 1.0)).z == pytest.approx(2.0)  # past it: its end


def test_a_vertical_edge_is_its_whole_column() -> None:
    f = PathFollower([wp("A", 1, 1, 1.0), wp("B", 1, 1, 3.0)])
    e = f.edge_at((1.0, 1.0, 1.2))
    assert e.z == pytest.approx(3.0) and e.grade == 0.0 and not np.any(e.direction)
    first = PathFollower([wp("B", 2, 0, 1.5)], start_index=0).edge_at((0.0, 0.0, 1.0))
    assert first.z == pytest.approx(1.5)  # no edge start known: the target's column
