"""Conflict detection and resolution on constructed scenarios, one per conflict kind."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.costs import CostModel
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario, parse_scenario
from gcs.conflicts import ConflictConfig, Trajectory, alternative_paths, detect, resolve, timed_path


def _scenario(nodes: dict[str, tuple[float, float, float]], boxes: list[dict] | None = None) -> Scenario:
    return parse_scenario(
        {
            "name": "conflicts",
            "arena": {"min": [-6, -6, 0], "max": [12, 6, 3], "boxes": boxes or []},
            "uavs": [
                {"id": "uav1", "home": {"position": [-5, -5, 0]}, "radius": 0.3},
                {"id": "uav2", "home": {"position": [-5, 5, 0]}, "radius": 0.3},
            ],
            "graph": {"nodes": [{"id": k, "position": list(v)} for k, v in nodes.items()]},
        }
    )


@pytest.fixture(scope="module")
def open_graph() -> WaypointGraph:
    nodes = {
        "A": (0.0, 0.0, 1.0),
        "B": (8.0, 0.0, 1.0),
        "D": (4.0, 3.0, 1.0),
        "E": (4.0, -3.0, 1.0),
        "P1": (0.0, -2.0, 1.5),
        "P2": (0.0, 2.0, 1.5),
        "Q1": (-2.0, 0.0, 1.5),
        "Q2": (2.0, 0.0, 1.5),
    }
    return WaypointGraph(_scenario(nodes))


def kinds(a: Trajectory, b: Trajectory, cfg: ConflictConfig | None = None) -> set[str]:
    return {c.kind for c in detect(a, b, cfg)}


def test_timed_path_uses_cruise_speed(open_graph: WaypointGraph) -> None:
    t = timed_path("uav1", ["A", "B"], open_graph, speed=2.0, start=10.0, start_dwell=1.0, goal_dwell=3.0)
    assert t.visits[0].leave == 11.0
    assert t.arrival == pytest.approx(15.0)
    assert t.end == pytest.approx(18.0)
    np.testing.assert_allclose(t.position_at(13.0), [4.0, 0.0, 1.0])


def test_timed_path_under_time_costs_climbs_at_the_limit() -> None:
    pos = {"A": (0.0, 0.0, 1.0), "B": (3.0, 4.0, 1.0), "C": (3.0, 4.0, 1.9)}
    model = CostModel("time", climb_speed=0.3)
    t = timed_path("uav1", ["A", "B", "C"], pos, speed=0.5, start=0.0, goal_dwell=0.0, costs=model)
    # 5 m level at 0.5 m/s, then 0.9 m up at 0.3 m/s (the distance model would take 1.8 s for it)
    assert [v.arrive for v in t.visits] == pytest.approx([0.0, 10.0, 13.0])
    d = timed_path("uav1", ["A", "B", "C"], pos, speed=0.5, start=0.0, goal_dwell=0.0, costs=CostModel("distance"))
    assert [v.arrive for v in d.visits] == pytest.approx([0.0, 10.0, 11.8])


def test_vertex_conflict_at_shared_goal(open_graph: WaypointGraph) -> None:
    a = timed_path("uav1", ["A", "B"], open_graph, 1.0, 0.0)
    b = timed_path("uav2", ["D", "B"], open_graph, 1.0, 3.0)  # D-B is 5 m: both reach B at t=8
    found = detect(a, b)
    vertex = [c for c in found if c.kind == "vertex"]
    assert vertex and vertex[0].where == "B"


def test_vertex_clear_when_time_apart(open_graph: WaypointGraph) -> None:
    a = timed_path("uav1", ["A", "B"], open_graph, 1.0, 0.0, goal_dwell=2.0)
    b = timed_path("uav2", ["D", "B"], open_graph, 1.0, 20.0)
    assert detect(a, b) == []


def test_head_on_edge_conflict(open_graph: WaypointGraph) -> None:
    a = timed_path("uav1", ["A", "B"], open_graph, 1.0, 0.0, goal_dwell=0.0)
    b = timed_path("uav2", ["B", "A"], open_graph, 1.0, 2.0, goal_dwell=0.0)
    assert "edge_head_on" in kinds(a, b)


def test_following_conflict(open_graph: WaypointGraph) -> None:
    a = timed_path("uav1", ["A", "B"], open_graph, 1.0, 0.0, goal_dwell=0.0)
    b = timed_path("uav2", ["A", "B"], open_graph, 1.0, 2.5, goal_dwell=0.0)
    assert "edge_following" in kinds(a, b)
    far = timed_path("uav2", ["A", "B"], open_graph, 1.0, 4.0, goal_dwell=0.0)
    cfg = ConflictConfig(min_separation=0.5, time_margin_s=0.5)
    assert "edge_following" not in kinds(a, far, cfg)


def test_overtaking_is_a_following_conflict(open_graph: WaypointGraph) -> None:
    slow = timed_path("uav1", ["A", "B"], open_graph, 0.5, 0.0, goal_dwell=0.0)
    fast = timed_path("uav2", ["A", "B"], open_graph, 4.0, 5.0, goal_dwell=0.0)
    cfg = ConflictConfig(following_headway_s=1.0)
    assert "edge_following" in kinds(slow, fast, cfg)


def test_crossing_segments_only_separation(open_graph: WaypointGraph) -> None:
    a = timed_path("uav1", ["P1", "P2"], open_graph, 1.0, 0.0, goal_dwell=0.0)
    b = timed_path("uav2", ["Q1", "Q2"], open_graph, 1.0, 0.0, goal_dwell=0.0)
    found = detect(a, b)
    assert [c.kind for c in found] == ["separation"]
    assert found[0].distance == pytest.approx(0.0, abs=1e-6)
    assert found[0].time == pytest.approx(2.0)
    late = timed_path("uav2", ["Q1", "Q2"], open_graph, 1.0, 2.0, goal_dwell=0.0)
    # b reaches the centre at t=4 when a is 2 m past it: clear.
    assert detect(a, late) == []


def test_resolve_without_conflict_keeps_shortest(open_graph: WaypointGraph) -> None:
    other = timed_path("uav1", ["P1", "P2"], open_graph, 1.0, 0.0)
    res = resolve("uav2", "D", "B", open_graph, 1.0, 100.0, [other])
    assert res.resolved and res.hold_s == 0 and not res.rerouted and res.found == []


def test_resolve_holds_for_a_landing_at_the_same_point(open_graph: WaypointGraph) -> None:
    # The paper's first delivery: uav1 lands at B for 5 s; uav2 is held until it is clear.
    landing = timed_path("uav1", ["A", "B"], open_graph, 1.0, 0.0, goal_dwell=5.0)
    res = resolve("uav2", "E", "B", open_graph, 1.0, 0.0, [landing])
    assert res.found and res.resolved
    assert res.hold_s > 0 and not res.rerouted
    assert res.trajectory.arrival >= landing.end + ConflictConfig().time_margin_s
    assert detect(res.trajectory, landing) == []


def test_resolve_reroutes_when_holding_cannot_help() -> None:
    nodes = {"A": (0.0, 0.0, 1.0), "B": (8.0, 0.0, 1.0), "D": (4.0, 3.0, 1.0)}
    g = WaypointGraph(_scenario(nodes))
    # uav1 crawls A->B and then sits at B; uav2 at B wants A. Holding at B meets uav1 there.
    crawl = timed_path("uav1", ["A", "B"], g, 0.2, 0.0, goal_dwell=30.0)
    res = resolve("uav2", "B", "A", g, 1.0, 0.0, [crawl])
    assert res.found and res.resolved and res.rerouted
    assert res.nodes == ["B", "D", "A"]
    assert detect(res.trajectory, crawl) == []


def test_unresolvable_conflict_is_reported() -> None:
    nodes = {"A": (0.0, 0.0, 1.0), "B": (8.0, 0.0, 1.0)}
    g = WaypointGraph(_scenario(nodes))
    parked = timed_path("uav1", ["B"], g, 1.0, 0.0, goal_dwell=1e6)
    res = resolve("uav2", "A", "B", g, 1.0, 0.0, [parked], ConflictConfig(max_hold_s=10.0))
    assert not res.resolved and res.remaining
    assert {c.kind for c in res.remaining} >= {"vertex"}


def test_alternatives_avoid_walls() -> None:
    nodes = {"A": (0.0, 0.0, 1.0), "B": (8.0, 0.0, 1.0), "N": (4.0, 4.0, 1.0), "S": (4.0, -4.0, 1.0)}
    wall = {"id": "w", "kind": "wall", "min": [3.9, -1.0, 0.0], "max": [4.1, 1.0, 3.0]}
    g = WaypointGraph(_scenario(nodes, [wall]))
    paths = alternative_paths(g, "A", "B", count=3, max_ratio=3.0)
    assert len(paths) >= 2
    assert all(len(p) == 3 and p[1] in {"N", "S"} for p in paths)


def test_cached_alternatives_are_per_graph_object() -> None:
    """A copy of a graph with an edge removed (a blocked edge) must not get the original's cached paths."""
    from gcs.mission.blocked import without_edges

    nodes = {"A": (0.0, 0.0, 1.0), "B": (8.0, 0.0, 1.0), "N": (4.0, 4.0, 1.0), "S": (4.0, -4.0, 1.0)}
    wall = {"id": "w", "kind": "wall", "min": [3.9, -1.0, 0.0], "max": [4.1, 1.0, 3.0]}
    g = WaypointGraph(_scenario(nodes, [wall]))
    both = alternative_paths(g, "A", "B", count=3, max_ratio=3.0)
    assert {p[1] for p in both} == {"N", "S"}
    both[0].append("mutated")  # callers get copies: the cache is not changed through them
    assert alternative_paths(g, "A", "B", count=3, max_ratio=3.0)[0][-1] == "B"
    cut = without_edges(g, frozenset({("A", "N")}))
    assert [p[1] for p in alternative_paths(cut, "A", "B", count=3, max_ratio=3.0)] == ["S"]


def test_delayed_shifts_everything_but_the_start(open_graph: WaypointGraph) -> None:
    t = timed_path("uav1", ["A", "D", "B"], open_graph, 1.0, 0.0)
    d = t.delayed(4.0)
    assert d.start == t.start and d.visits[0].leave == t.visits[0].leave + 4.0
    assert d.arrival == pytest.approx(t.arrival + 4.0)


@pytest.mark.parametrize("start_dwell", [0.0, 2.5])
def test_held_arrays_equal_the_arrays_of_the_delayed_trajectory(open_graph: WaypointGraph, start_dwell: float) -> None:
    # resolve() shifts the candidate's arrays per hold instead of building traj.delayed(h):
    # the two must be the same numbers, with and without a dwell at the start node.
    from gcs.conflicts import _arrays, _held_arrays

    traj = timed_path("uav2", ["A", "D", "B"], open_graph, 1.5, 3.0, start_dwell=start_dwell, goal_dwell=4.0)
    holds = [0.0, 1.0, 7.0, 42.5]
    for h, got in zip(holds, _held_arrays(_arrays(traj), holds), strict=True):
        want = _arrays(traj.delayed(h))
        for name in ("pos", "arrive", "leave", "t0", "t1", "p0", "p1", "lo", "hi"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=f"{name} at hold {h}")
        assert got.edges == want.edges


def test_packed_hits_on_held_arrays_match_delayed_trajectories() -> None:
    # The fast path gives the same verdict per hold as checking each delayed trajectory.
    from gcs.conflicts import _arrays, _held_arrays, _Pack, hold_schedule

    nodes = {f"N{i}": (-4.0 + 3.0 * (i % 5), -4.0 + 3.0 * (i // 5), 1.0) for i in range(15)}
    g = WaypointGraph(_scenario(nodes))
    ids = list(nodes)
    cfg = ConflictConfig()
    others = [timed_path(f"o{k}", g.path(ids[k], ids[-1 - k]), g, 1.0, 0.0, goal_dwell=3.0) for k in range(5)]
    holds = hold_schedule(cfg)
    verdicts = set()
    for a, b in [(ids[6], ids[1]), (ids[2], ids[9]), (ids[-1], ids[0])]:
        traj = timed_path("me", g.path(a, b), g, 1.0, 0.0)
        pack = _Pack(others, cfg, _arrays(traj).lo - 50, _arrays(traj).hi + 50, 0.0)
        slow = pack.hits([traj.delayed(h) for h in holds], cfg)
        fast = pack.hits_arrays(_held_arrays(_arrays(traj), holds), cfg)
        np.testing.assert_array_equal(fast, slow)
        verdicts.update(slow.tolist())
    assert verdicts == {True, False}  # both outcomes were exercised


def _arrays_from_pieces(t: Trajectory) -> dict[str, np.ndarray]:
    """The conflict arrays written out from the trajectory's own pieces and visits."""
    pieces = t.pieces()
    pos = np.array([v.position for v in t.visits], dtype=np.float64)
    return {
        "pos": pos,
        "arrive": np.array([v.arrive for v in t.visits]),
        "leave": np.array([v.leave for v in t.visits]),
        "t0": np.array([p[0] for p in pieces], dtype=np.float64),
        "t1": np.array([p[1] for p in pieces], dtype=np.float64),
        "p0": np.array([p[2] for p in pieces], dtype=np.float64).reshape(-1, 3),
        "p1": np.array([p[3] for p in pieces], dtype=np.float64).reshape(-1, 3),
        "lo": pos.min(axis=0),
        "hi": pos.max(axis=0),
    }


_coord = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    p=st.tuples(_coord, _coord, st.floats(0.0, 3.0)), arrive=st.floats(0.0, 1e5), dwell=st.sampled_from([0.0, 0.5, 2.0])
)
def test_a_parked_stay_gets_the_arrays_of_its_pieces(
    p: tuple[float, float, float], arrive: float, dwell: float
) -> None:
    # A one-visit trajectory's arrays are built directly (thousands at a mission start):
    # the same values as from its pieces, with and without a dwell.
    from gcs.conflicts import Visit, _arrays

    t = Trajectory("parked", (Visit("N", p, arrive, arrive + dwell),))
    got, want = _arrays(t), _arrays_from_pieces(t)
    for name, value in want.items():
        np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)
        assert getattr(got, name).shape == value.shape, name
    assert got.edges == {}


@settings(max_examples=200, deadline=None)
@given(
    stays=st.lists(st.tuples(_coord, _coord, st.floats(0.0, 40.0), st.booleans()), min_size=0, max_size=12),
    box=st.tuples(_coord, _coord, st.floats(0.0, 6.0), st.floats(0.0, 6.0)),
    t0=st.floats(0.0, 50.0),
)
def test_the_pack_keeps_exactly_the_trajectories_within_reach(
    stays: list[tuple[float, float, float, bool]], box: tuple[float, float, float, float], t0: float
) -> None:
    # _near picks the others in one numpy pass; the rule, one trajectory at a time: not over
    # before t0 (with the margins) and its bounding box within reach of the candidate's box.
    from gcs.conflicts import _arrays, _near

    cfg = ConflictConfig()
    others = []
    for k, (x, y, start, moving) in enumerate(stays):
        nodes = {"a": (x, y, 1.0), "b": (x + 3.0, y - 1.0, 1.5)}
        others.append(timed_path(f"o{k}", ["a", "b"] if moving else ["a"], nodes, 1.0, start, goal_dwell=2.0))
    lo = np.array([box[0], box[1], 1.0])
    hi = lo + np.array([box[2], box[3], 0.5])
    reach = max(cfg.vertex_radius, cfg.min_separation)

    def kept(o: Trajectory) -> bool:
        a = _arrays(o)
        gap = np.maximum(np.maximum(a.lo - hi, lo - a.hi), 0.0)
        return o.end + cfg.time_margin_s + cfg.following_headway_s >= t0 and float(np.linalg.norm(gap)) <= reach

    assert [o.uav_id for o, _ in _near(others, cfg, lo, hi, t0)] == [o.uav_id for o in others if kept(o)]
