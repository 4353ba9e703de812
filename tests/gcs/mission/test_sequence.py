"""Missions in sequence: a new mission plans from where the last one left the UAVs (issue 19)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.mission import MissionState, create_mission
from tests.gcs.mission.conftest import Rig


@pytest.fixture
def demo_rig(demo_scenario: Scenario, tmp_path: Path) -> Rig:
    return Rig(demo_scenario, WaypointGraph(demo_scenario), tmp_path / "gcs.db")


def _fly(rig: Rig, spec: str, mission_id: str, start_nodes: dict[str, str] | None):
    m = create_mission(
        rig.scenario,
        rig.graph,
        spec,
        mission_id,
        rig.scenario_id,
        rig.bus,
        rig.store,
        "greedy",
        rig.clock,
        start_nodes=start_nodes,
    )
    fleet = rig.fleet(m)
    fleet.connect_all()
    first = m.start()
    fleet.deliver(first)
    fleet.run()
    return m, fleet, first


def test_second_mapping_mission_plans_from_where_the_first_left_the_uavs(demo_rig: Rig) -> None:
    m1, _, _ = _fly(demo_rig, "mapping", "m1", None)
    assert m1.state == MissionState.COMPLETED
    where = {u: r.node for u, r in m1.uavs.items()}
    assert where == {"uav1": "HB", "uav2": "HA"}  # the demo's mapping swaps the take-off sites

    m2, _fleet, first = _fly(demo_rig, "mapping", "m2", where)
    starts = {uav: msg.path[0].node for uav, msg in first if isinstance(msg, proto.Assignment)}
    assert starts == where, "uav1 was planned from HA while parked at HB (issue 19)"
    for a in m2.assignments.values():  # every path is a graph path from where the UAV was
        assert all(m2.graph.has_edge(x, y) for x, y in zip(a.nodes[:-1], a.nodes[1:], strict=True))
    assert m2.state == MissionState.COMPLETED
    done = Counter(e.data["task"] for e in demo_rig.kinds("task_completed") if e.mission_id == "m2")
    assert set(done) == set(m2.tasks) and set(done.values()) == {1}
    assert {u: r.node for u, r in m2.uavs.items()} == {"uav1": "HB", "uav2": "HA"}  # the spec's final nodes
    (created,) = [e for e in demo_rig.kinds("mission_created") if e.mission_id == "m2"]
    assert created.data["start_nodes"] == where


def test_delivery_after_mapping_starts_where_mapping_ended(demo_rig: Rig) -> None:
    m1, _, _ = _fly(demo_rig, "mapping", "m1", None)
    where = {u: r.node for u, r in m1.uavs.items()}
    m2, _fleet, first = _fly(demo_rig, "delivery", "m2", where)
    starts = {uav: msg.path[0].node for uav, msg in first if isinstance(msg, proto.Assignment)}
    assert starts == {u: where[u] for u in starts} and starts
    assert m2.state == MissionState.COMPLETED
    for u, r in m2.uavs.items():  # each delivery UAV ends at its final node (home)
        assert r.node == m2.final_node(u)


def test_unknown_start_nodes_fall_back_to_home(demo_rig: Rig) -> None:
    m = create_mission(
        demo_rig.scenario,
        demo_rig.graph,
        "mapping",
        "m1",
        demo_rig.scenario_id,
        demo_rig.bus,
        start_nodes={"uav1": "nowhere"},
    )
    assert m.uavs["uav1"].node == "HA" and m.uavs["uav2"].node == "HB"
