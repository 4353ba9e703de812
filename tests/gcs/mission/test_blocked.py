"""Blocked-edge recovery (issue 18): a UAV's report marks the edge for its class and the mission re-plans."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path

import pytest

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.mission import EventBus, MissionInputError, MissionState, restore_mission
from gcs.mission.blocked import BlockedEdges, edge_key, without_edges
from gcs.mission.records import Event
from gcs.store import SqliteStore
from tests.gcs.mission.conftest import Rig


@pytest.fixture
def demo_rig(demo_scenario: Scenario, tmp_path: Path) -> Rig:
    return Rig(demo_scenario, WaypointGraph(demo_scenario), tmp_path / "gcs.db")


def _started(rig: Rig):
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    cmds = m.start()
    fleet.deliver(cmds)  # uav1's reports on its first assignment are superseded by the re-plan
    return m, fleet, dict(cmds)


def _edges(nodes: list[str]) -> set[tuple[str, str]]:
    return {edge_key(a, b) for a, b in itertools.pairwise(nodes)}


def _blocked(a: proto.Assignment, stalled: float = 10.0) -> proto.Blocked:
    p = a.path[0].position
    return proto.Blocked(
        assignment_id=a.assignment_id, from_node=a.path[0].node, to_node=a.path[1].node, position=p, stalled_s=stalled
    )


def test_blocked_edge_is_marked_alerted_and_the_task_replanned_around_it(demo_rig: Rig) -> None:
    m, fleet, first = _started(demo_rig)
    a = first["uav1"]
    assert isinstance(a, proto.Assignment)
    edge = edge_key(a.path[0].node, a.path[1].node)
    task = a.task
    out = m.handle_blocked("uav1", _blocked(a))

    (alert,) = demo_rig.kinds("edge_blocked")
    assert alert.severity == "warning" and (alert.data["a"], alert.data["b"]) == edge
    assert alert.data["stalled_s"] == 10.0 and alert.uav_id == "uav1"
    assert m.assignments[a.assignment_id].status == "cancelled"
    assert [e.data["task"] for e in demo_rig.kinds("task_released")] == [task]
    new = [msg for uav, msg in out if uav == "uav1" and isinstance(msg, proto.Assignment)]
    assert new, f"uav1 must get a new route or task at once, got {out}"
    assert new[0].path[0].node == a.path[0].node
    assert edge not in _edges([p.node for p in new[0].path])
    assert edge in m.blocked.for_radius(0.4)

    fleet.deliver(out)
    fleet.run()
    assert m.state == MissionState.COMPLETED
    done = Counter(e.data["task"] for e in demo_rig.kinds("task_completed"))
    assert set(done) == set(m.tasks) and set(done.values()) == {1}
    later = [x for x in m.assignments.values() if x.id > a.assignment_id]
    assert all(edge not in _edges(x.nodes) for x in later), "no UAV of that class is planned over the edge again"


def test_a_larger_uav_is_blocked_too_a_smaller_one_is_not() -> None:
    marks = BlockedEdges()
    marks.mark("T1", "HA", 0.4, "uav1", 0.0, "stuck")
    assert marks.for_radius(0.5) == {("HA", "T1")}
    assert marks.for_radius(0.3) == frozenset()
    marks.mark("HA", "T1", 0.3, "uav2", 1.0, "stuck too")  # a smaller one got stuck: widen the mark
    assert marks.for_radius(0.3) == {("HA", "T1")}


def test_operator_clears_the_mark(demo_rig: Rig) -> None:
    m, fleet, first = _started(demo_rig)
    a = first["uav1"]
    fleet.deliver(m.handle_blocked("uav1", _blocked(a)))
    assert m.graph_for("uav1") is not m.graph
    with pytest.raises(KeyError, match="not marked blocked"):
        m.clear_blocked("HA", "HB")
    with pytest.raises(ValueError, match="both ends"):
        m.clear_blocked("HA")
    m.clear_blocked(a.path[1].node, a.path[0].node, "door opened")
    assert len(m.blocked) == 0 and m.graph_for("uav1") is m.graph
    (cleared,) = demo_rig.kinds("edge_cleared")
    assert cleared.data["reason"] == "door opened"


def test_a_task_nobody_can_reach_is_a_critical_alert(demo_rig: Rig) -> None:
    m, _fleet, first = _started(demo_rig)
    g = m.graph
    a = first["uav1"]
    goal = a.path[-1].node
    for nb in [e.b if e.a == goal else e.a for e in g.edges if goal in (e.a, e.b)]:
        if edge_key(nb, goal) != edge_key(a.path[-2].node, goal):
            m.blocked.mark(nb, goal, 0.4, "uav2", 0.0, "seen blocked")
    last = proto.Blocked(
        assignment_id=a.assignment_id,
        from_node=a.path[-2].node,
        to_node=goal,
        position=a.path[-2].position,
        stalled_s=12.0,
    )
    out = m.handle_blocked("uav1", last)
    (alert,) = demo_rig.kinds("task_unreachable")
    assert alert.severity == "critical" and alert.data["task"] == a.task
    assert all(getattr(msg, "task", None) != a.task for _, msg in out)


def test_a_report_for_an_edge_not_on_the_path_is_refused(demo_rig: Rig) -> None:
    m, _, first = _started(demo_rig)
    a = first["uav1"]
    bad = proto.Blocked(assignment_id=a.assignment_id, from_node="HB", to_node="T8", position=(0, 0, 1), stalled_s=9)
    with pytest.raises(MissionInputError, match="not an edge of assignment"):
        m.handle_blocked("uav1", bad)
    assert len(m.blocked) == 0


def test_without_edges_recomputes_paths(demo_scenario: Scenario) -> None:
    g = WaypointGraph(demo_scenario)
    assert g.path("HA", "T7") == ["HA", "T7"]
    h = without_edges(g, frozenset({edge_key("HA", "T7")}))
    p = h.path("HA", "T7")
    assert len(p) == 3 and h.distance("HA", "T7") > g.distance("HA", "T7")
    assert g.path("HA", "T7") == ["HA", "T7"]  # the original is untouched


def test_marks_survive_a_restart_of_the_ground_station(demo_rig: Rig, tmp_path: Path) -> None:
    m, fleet, first = _started(demo_rig)
    a1, a2 = first["uav1"], first["uav2"]
    fleet.deliver(m.handle_blocked("uav1", _blocked(a1, 11.0)))
    fleet.deliver(m.handle_blocked("uav2", _blocked(a2, 12.0)))
    kept = edge_key(a1.path[0].node, a1.path[1].node)
    gone = edge_key(a2.path[0].node, a2.path[1].node)
    assert kept != gone and len(m.blocked) == 2
    m.clear_blocked(*gone, "door opened")
    demo_rig.store.close()

    store = SqliteStore(tmp_path / "gcs.db")
    bus = EventBus(clock=demo_rig.clock)
    restored: list = []
    bus.subscribe(restored.append)
    m2 = restore_mission(store.mission("m1"), demo_rig.scenario, demo_rig.graph, bus, store, demo_rig.clock)
    assert set(m2.blocked.marks) == {kept}
    mark = m2.blocked.marks[kept]
    assert (mark.uav_id, mark.radius) == ("uav1", 0.4) and "11.0 s" in mark.reason
    assert kept in m2.blocked.for_radius(0.4) and m2.graph_for("uav1") is not m2.graph
    (note,) = [e for e in restored if e.kind == "mission_restored"]
    assert note.data["blocked_edges"] == 1


def test_replay_skips_malformed_events_and_applies_clearings_in_order() -> None:
    ev = [
        Event(1.0, "edge_blocked", "m1", "uav1", {"a": "T1", "b": "HA", "radius": 0.4}),
        Event(2.0, "edge_blocked", "m1", "uav1", {"a": "T2"}),  # no other end: skipped
        Event(3.0, "edge_cleared", "m1", "uav1", {"a": "HA", "b": "T1"}),
        Event(4.0, "edge_blocked", "m1", "uav2", {"a": "T3", "b": "T1", "radius": 0.3, "stalled_s": 9.5}),
    ]
    marks = BlockedEdges.from_events(ev)
    assert set(marks.marks) == {("T1", "T3")} and marks.marks[("T1", "T3")].radius == 0.3
