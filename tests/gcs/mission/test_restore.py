"""A mission rebuilt from the store after a restart carries on without losing or repeating tasks."""

from __future__ import annotations

from collections import Counter

import pytest

from coopsar import protocol as proto
from gcs.mission import EventBus, MissionState, restore_mission
from gcs.store import SqliteStore
from tests.gcs.mission.scripted import ScriptedFleet


def test_restart_mid_mapping_resumes(rig, tmp_path) -> None:
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    fleet.run(until=rig.clock.t + 25.0)
    done_before = {t.id for t in m.tasks.values() if t.status == "done"}
    held_before = {t.id: t.uav for t in m.tasks.values() if t.status == "assigned"}
    assert done_before and len(done_before) < len(m.tasks)
    rig.store.close()

    # "Kill" the server: drop every in-memory object, reopen the file.
    store = SqliteStore(tmp_path / "gcs.db")
    bus = EventBus(clock=rig.clock)
    bus.subscribe(store.add_event)
    (record,) = store.missions((MissionState.RUNNING,))
    m2 = restore_mission(record, rig.scenario, rig.graph, bus, store, rig.clock)
    assert {t.id for t in m2.tasks.values() if t.status == "done"} == done_before
    assert {t.id: t.uav for t in m2.tasks.values() if t.status == "assigned"} == held_before
    fleet2 = ScriptedFleet(m2, rig.clock)
    fleet2.connect_all()
    for u in m2.uavs:
        again = m2.current_message(u)
        if again is not None:  # the welcome carries it; the UAV carries on from where it is
            first = again.path[0].node
            reached = m2.assignments[again.assignment_id].reached
            rest = [p for p in again.path if p.node not in reached or p.node == (reached[-1] if reached else first)]
            fleet2.deliver([(u, again.model_copy(update={"path": rest}))])
        else:
            fleet2.request(u)
    fleet2.run()
    assert m2.state == MissionState.COMPLETED
    counts = Counter(e.data["task"] for e in store.events("m1", kind="task_completed", limit=10000))
    assert set(counts) == set(m2.tasks)
    assert all(c == 1 for c in counts.values()), counts
    assert [e for e in store.events("m1", kind="mission_restored")]


def test_request_after_restart_resends_open_assignment(rig, tmp_path) -> None:
    m = rig.mission("mapping")
    m.set_online("uav1", True)
    m.start()
    a = m.handle_request("uav1", proto.TaskRequest(request_id=1))[0][1]
    rig.store.close()
    store = SqliteStore(tmp_path / "gcs.db")
    m2 = restore_mission(store.mission("m1"), rig.scenario, rig.graph, EventBus(clock=rig.clock), store, rig.clock)
    again = m2.handle_request("uav1", proto.TaskRequest(request_id=2))[0][1]
    assert again == a.model_copy(update={"request_id": 2})  # the same assignment, answering this request
    nxt = m2.handle_request("uav2", proto.TaskRequest(request_id=3))[0][1]
    assert isinstance(nxt, proto.Assignment) and nxt.assignment_id > a.assignment_id and nxt.task != a.task


def test_a_uav_whose_failsafe_flew_it_home_during_the_outage_is_planned_from_home(rig, tmp_path) -> None:
    """Issue 19: the restart outlasted the agent's link-loss failsafe; it hands its leg back.

    The restored mission cancels the leg, warns the operator (``uav_failsafe``), puts the
    task back in the pool and plans the UAV from the node it reports; every task is still
    done exactly once.
    """
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.run(until=rig.clock.t + 12.0)
    a = m.current("uav1")
    assert a is not None and a.task is not None
    rig.store.close()

    store = SqliteStore(tmp_path / "gcs.db")
    events: list = []
    bus = EventBus(clock=rig.clock)
    bus.subscribe(store.add_event)
    bus.subscribe(events.append)
    (record,) = store.missions((MissionState.RUNNING,))
    m2 = restore_mission(record, rig.scenario, rig.graph, bus, store, rig.clock)
    home = rig.graph.home_node("uav1")
    report = proto.Abandoned(
        assignment_id=a.id, reason="link-loss failsafe (rtl)", node=home, position=(0.0, 0.0, 0.0), landed=True
    )
    fleet2 = ScriptedFleet(m2, rig.clock)
    fleet2.connect_all()
    out = m2.handle_abandoned("uav1", report)

    (warn,) = [e for e in events if e.kind == "uav_failsafe"]
    assert warn.severity == "warning" and warn.uav_id == "uav1"
    assert warn.data["task"] == a.task and warn.data["node"] == home and warn.data["landed"] is True
    assert m2.assignments[a.id].status == "cancelled"
    assert [e.data["task"] for e in events if e.kind == "task_released"] == [a.task]
    new = [msg for uav, msg in out if uav == "uav1"]
    assert new and isinstance(new[0], proto.Assignment) and new[0].path[0].node == home, new
    assert m2.handle_abandoned("uav1", report) == []  # a repeat after another reconnect changes nothing
    assert len([e for e in events if e.kind == "uav_failsafe"]) == 1

    fleet2.deliver(out)
    for u in m2.uavs:
        again = m2.current_message(u)
        if again is not None and u != "uav1":
            fleet2.deliver([(u, again)])
    fleet2.run()
    assert m2.state == MissionState.COMPLETED
    done = Counter(e.data["task"] for e in events if e.kind == "task_completed")
    assert set(done) | {t.id for t in m.tasks.values() if t.status == "done"} == set(m2.tasks)
    assert set(done.values()) == {1}


def test_an_abandoned_report_naming_an_unknown_node_is_refused(rig) -> None:
    from gcs.mission import MissionInputError

    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    first = dict(m.start())
    bad = proto.Abandoned(
        assignment_id=first["uav1"].assignment_id, reason="rtl", node="Z9", position=(0, 0, 0), landed=True
    )
    with pytest.raises(MissionInputError, match="unknown node 'Z9'"):
        m.handle_abandoned("uav1", bad)
    assert m.current("uav1") is not None and m.current("uav1").id == first["uav1"].assignment_id
