"""A mission rebuilt from the store after a restart carries on without losing or repeating tasks."""

from __future__ import annotations

from collections import Counter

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
