"""The cost model against hand-computed cases: segment times, detours in time, dwell on arrival."""

from __future__ import annotations

import gc
import math
import weakref

import numpy as np
import pytest

from coopsar.costs import CLIMB_SPEED, CostModel, CostTable, shared_table
from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, parse_scenario, shipped_scenario
from gcs.allocation.instance import from_scenario


def ridge_scenario(cruise: tuple[float, ...] = (0.6,)):
    """H and T at 1 m, joined over a 3.5 m ridge node U (short in metres, slow in time) or
    around it through L1, L2 at 1 m (long in metres, level)."""
    nodes = [
        {"id": "H", "position": [0.0, 0.0, 1.0], "kind": "home"},
        {"id": "U", "position": [3.0, 0.0, 3.5], "kind": "waypoint"},
        {"id": "T", "position": [6.0, 0.0, 1.0], "kind": "task"},
        {"id": "L1", "position": [0.0, 4.0, 1.0], "kind": "waypoint"},
        {"id": "L2", "position": [6.0, 4.0, 1.0], "kind": "waypoint"},
    ]
    uavs = [
        {"id": f"uav{i + 1}", "home": {"position": [0.0, 0.0, 0.0]}, "home_node": "H", "cruise_speed": c}
        for i, c in enumerate(cruise)
    ]
    return parse_scenario(
        {
            "name": "ridge",
            "arena": {"min": [-1.0, -1.0, 0.0], "max": [7.0, 5.0, 4.5], "boxes": []},
            "uavs": uavs,
            "graph": {"nodes": nodes, "edges": [["H", "U"], ["U", "T"], ["H", "L1"], ["L1", "L2"], ["L2", "T"]]},
            "missions": [{"type": "mapping", "id": "map", "tasks": ["T"]}],
        }
    )


def test_segment_costs_hand_computed() -> None:
    pts = [(0.0, 0.0, 0.0), (3.0, 4.0, 0.0), (3.0, 4.0, 0.6), (0.0, 0.0, 1.2)]
    t = CostModel("time", cruise_speed=0.5, climb_speed=0.3).segment_costs(pts)
    # 5 m level at 0.5 m/s; 0.6 m climb at 0.3 m/s; 5 m across plus 0.6 m up, flown one after the other
    np.testing.assert_allclose(t, [10.0, 2.0, 10.0 + 2.0])
    d = CostModel("distance").segment_costs(pts)
    np.testing.assert_allclose(d, [5.0, 0.6, math.sqrt(25 + 0.36)])


def test_time_shortest_path_avoids_the_climb() -> None:
    graph = WaypointGraph(ridge_scenario())
    dist = CostTable(graph, CostModel("distance"))
    time = CostTable(graph, CostModel("time", cruise_speed=0.6, climb_speed=0.3))
    over = 2 * math.hypot(3.0, 2.5)
    assert dist.between("H", "T") == pytest.approx(over)
    assert dist.path("H", "T") == ["H", "U", "T"]
    # over the ridge: 2 x (3 m / 0.6 + 2.5 m / 0.3) = 26.67 s; around it: 14 m / 0.6 = 23.33 s
    assert time.between("H", "T") == pytest.approx(14.0 / 0.6)
    assert time.path("H", "T") == ["H", "L1", "L2", "T"]
    assert time.between("H", "U") == pytest.approx(3.0 / 0.6 + 2.5 / 0.3)


def test_dwell_hand_computed() -> None:
    m = CostModel("time", climb_speed=0.3, pass_through_s=1.5, sync_hold_s=5.0)
    assert m.dwell("pass_through") == 1.5
    assert m.dwell("delivery", drop_m=1.0, land_duration_s=5.0) == pytest.approx(2 * 1.0 / 0.3 + 5.0)
    assert m.dwell("sync", drop_m=1.0, land_duration_s=5.0) == pytest.approx(2 * 1.0 / 0.3 + 5.0 + 5.0)
    assert m.dwell("none") == 0.0
    d = CostModel("distance")
    assert d.dwell("pass_through") == 0.0 and d.dwell("sync", drop_m=1.0, land_duration_s=5.0) == 0.0


def test_instance_charges_dwell_on_arrival_only() -> None:
    inst = from_scenario(ridge_scenario(), costs="time")
    # row 0: the UAV landed at H (4 s take-off); column 1: the task T (1.5 s pass-through
    # dwell on arrival)
    assert inst.dist[0, 1] == pytest.approx(4.0 + 14.0 / 0.6 + 1.5)
    assert inst.dist[1, 0] == pytest.approx(14.0 / 0.6)
    assert inst.dist[1, 1] == 0.0


def test_only_a_grounded_uav_pays_the_take_off() -> None:
    m = CostModel("time", takeoff_s=3.0)
    assert (m.start_dwell(grounded=True), m.start_dwell(grounded=False)) == (3.0, 0.0)
    assert CostModel("distance").start_dwell(grounded=True) == 0.0
    with pytest.raises(ValueError, match="takeoff_s"):
        CostModel("time", takeoff_s=-1.0)


def test_team_plans_at_its_slowest_cruise_speed() -> None:
    model = CostModel.for_scenario(ridge_scenario(cruise=(0.6, 0.4)), "time")
    assert model.cruise_speed == 0.4
    assert CostModel.for_scenario(ridge_scenario(), "time", cruise_speed=1.0).cruise_speed == 1.0


def test_distance_model_reproduces_the_graph() -> None:
    s = load_scenario(shipped_scenario("sapience"))
    graph = WaypointGraph(s)
    np.testing.assert_array_equal(CostTable(graph).cost, graph.dist)
    inst = from_scenario(s)
    n = inst.n_uavs
    idx = [graph.index[graph.home_node(u.id)] for u in s.uavs] + [graph.index[t] for t in inst.task_ids]
    np.testing.assert_array_equal(inst.dist, graph.dist[np.ix_(idx, idx)])
    assert n == 2


def test_time_matrix_of_a_shipped_building_prices_the_climbs() -> None:
    """Sapience has nodes at 1 m and 2 m: every pair across levels costs its climb at 0.3 m/s at least."""
    s = load_scenario(shipped_scenario("sapience"))
    graph = WaypointGraph(s)
    time = CostTable(graph, CostModel.for_scenario(s, "time")).cost
    dz = np.abs(graph.positions[:, None, 2] - graph.positions[None, :, 2])
    assert np.all(time >= dz / CLIMB_SPEED - 1e-9)
    assert np.all(time >= graph.dist / 0.6 - 1e-9)  # never faster than level flight at cruise speed
    assert (dz > 0.5).any()


def test_climb_limit_matches_the_agents() -> None:
    from agents.safety import SafetyConfig
    from coopsar.guidance_io import ActionScale

    assert CostModel().climb_speed == SafetyConfig().vz_max == ActionScale().v_z


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"kind": "speed"}, "kind"),
        ({"kind": "time", "cruise_speed": 0.0}, "cruise_speed"),
        ({"kind": "time", "climb_speed": -1.0}, "climb_speed"),
        ({"kind": "time", "pass_through_s": -1.0}, "pass_through_s"),
    ],
)
def test_bad_models_are_refused_by_name(kwargs: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        CostModel(**kwargs)


def test_bad_dwell_requests_are_refused() -> None:
    m = CostModel("time")
    with pytest.raises(ValueError, match="dwell kind"):
        m.dwell("hover")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="drop_m"):
        m.dwell("delivery", drop_m=-1.0)
    graph = WaypointGraph(ridge_scenario())
    with pytest.raises(ValueError, match="task_dwell"):
        CostTable(graph, m).matrix([0], [2], [1.0, 2.0])


def test_flight_times_hand_computed() -> None:
    pts = [(0.0, 0.0, 0.0), (3.0, 4.0, 0.0), (3.0, 4.0, 0.6)]
    # the UAV's own cruise speed, not the model's: 5 m at 0.25 m/s, then 0.6 m up at the limit
    t = CostModel("time", cruise_speed=0.5, climb_speed=0.3).flight_times(pts, 0.25)
    np.testing.assert_allclose(t, [20.0, 2.0])
    d = CostModel("distance").flight_times(pts, 0.25)
    np.testing.assert_allclose(d, [20.0, 2.4])
    with pytest.raises(ValueError, match="cruise_speed"):
        CostModel("time").flight_times(pts, 0.0)


def test_a_shared_table_is_built_once_per_graph_and_model_and_dies_with_its_graph() -> None:
    graph = WaypointGraph(ridge_scenario())
    time_model = CostModel("time", cruise_speed=0.6, climb_speed=0.3)
    first = shared_table(graph, time_model)
    assert shared_table(graph, time_model) is first
    assert shared_table(graph, CostModel("distance")) is not first
    assert shared_table(WaypointGraph(ridge_scenario()), time_model) is not first
    alive = weakref.ref(graph)
    del graph, first
    gc.collect()
    assert alive() is None  # a server that loads scenario after scenario keeps only the current graph
