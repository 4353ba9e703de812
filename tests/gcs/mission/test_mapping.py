"""Mapping mission on sapience with scripted UAVs: coverage, conflicts, views, drops."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from coopsar import protocol as proto
from gcs.allocation.base import IDLE
from gcs.mission import MissionState


def run_mapping(rig, allocator: str = "greedy"):
    m = rig.mission("mapping", allocator)
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    for u in m.uavs:
        fleet.request(u)
    fleet.run()
    return m, fleet


def test_mapping_visits_every_task_once_and_returns_home(rig) -> None:
    m, fleet = run_mapping(rig)
    done = Counter(e.data["task"] for e in rig.kinds("task_completed"))
    assert set(done) == set(rig.scenario.mission("mapping").tasks)
    assert all(c == 1 for c in done.values())
    assert m.state == MissionState.COMPLETED
    assert rig.kinds("conflict_unresolved") == []
    for u, log in fleet.log.items():
        assert log.errors == []
        assert log.complete
        assert m.uavs[u].node == m.graph.home_node(u)
    by = Counter(e.uav_id for e in rig.kinds("task_completed"))
    assert len(by) == 2, "both UAVs must share the work"


def test_assignment_paths_are_graph_paths(rig) -> None:
    m, _ = run_mapping(rig)
    for a in m.assignments.values():
        for x, y in zip(a.nodes[:-1], a.nodes[1:], strict=True):
            assert m.graph.has_edge(x, y), f"{x}-{y} is not a flyable edge"


def test_lifecycle_transitions_are_events(rig) -> None:
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    fleet.run(until=rig.clock.t + 3.0)
    holds = m.pause()
    assert holds and all(isinstance(msg, proto.Hold) for _, msg in holds)
    idle = m.handle_request("uav1", proto.TaskRequest(request_id=99))
    assert isinstance(idle[0][1], (proto.Idle, proto.Assignment))
    with pytest.raises(ValueError, match="cannot go from paused to paused"):
        m.pause()
    resumed = m.resume()
    assert any(isinstance(msg, proto.Resume) for _, msg in resumed)
    m.abort("test")
    with pytest.raises(ValueError, match="final state"):
        m.resume()
    moves = [(e.data["from"], e.data["to"]) for e in rig.kinds("mission_state")]
    assert moves == [("draft", "running"), ("running", "paused"), ("paused", "running"), ("running", "aborted")]
    assert rig.store.mission("m1").state == MissionState.ABORTED


def test_request_before_start_is_idle(rig) -> None:
    m = rig.mission("mapping")
    out = m.handle_request("uav1", proto.TaskRequest(request_id=1))
    assert isinstance(out[0][1], proto.Idle) and "not started" in out[0][1].reason


def test_graph_views_follow_assignments(rig) -> None:
    m = rig.mission("mapping")
    m.set_online("uav1", True)
    m.start()
    out = m.handle_request("uav1", proto.TaskRequest(request_id=1))
    a = out[0][1]
    assert isinstance(a, proto.Assignment)
    assert m.view("uav1").status[a.task] == "mine"
    assert m.view("uav2").status[a.task] == "claimed"
    assert m.view("uav2").holder[a.task] == "uav1"
    v = m.view("uav2").version
    m.handle_reached("uav1", proto.Reached(assignment_id=a.assignment_id, node=a.path[-1].node))
    assert m.view("uav2").status[a.task] == "visited" and m.view("uav2").version > v


def test_dropped_uav_tasks_finished_by_the_other(rig) -> None:
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    fleet.run(until=rig.clock.t + 12.0)
    held = [t.id for t in m.tasks.values() if t.status == "assigned" and t.uav == "uav2"]
    assert held, "uav2 should be flying to a task when it drops"
    fleet.offline.add("uav2")
    m.set_online("uav2", False)
    fleet.deliver(m.drop("uav2", "link lost for 5.0 s"))
    fleet.run()
    done = Counter(e.data["task"] for e in rig.kinds("task_completed"))
    assert set(done) == set(m.tasks) and all(c == 1 for c in done.values())
    assert held[0] in {e.data["task"] for e in rig.kinds("task_completed") if e.uav_id == "uav1"}
    assert [e.data["task"] for e in rig.kinds("task_released")] == held
    assert m.state == MissionState.COMPLETED


def test_drop_after_return_retasks_a_finished_uav(rig) -> None:
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    # Run until uav1 is finished or returning, then drop uav2 holding a task.
    for _ in range(5000):
        if not fleet.step():
            break
        pending = [t for t in m.tasks.values() if t.status != "done"]
        if m.uavs["uav1"].phase in {"returning", "finished"} and any(t.uav == "uav2" for t in pending):
            break
    if m.uavs["uav1"].phase not in {"returning", "finished"}:
        pytest.skip("allocation never left uav1 idle while uav2 held a task")
    fleet.offline.add("uav2")
    m.set_online("uav2", False)
    fleet.deliver(m.drop("uav2", "battery 12%"))
    fleet.run()
    assert all(t.status == "done" for t in m.tasks.values())
    assert m.state == MissionState.COMPLETED


def test_invalid_allocator_output_is_replaced(rig) -> None:
    m = rig.mission("mapping")

    class Broken:
        name = "broken"

        def reset(self) -> None: ...

        def allocate(self, state):
            return np.array([999] * state.n_uavs)

    m.allocator = Broken()
    m.set_online("uav1", True)
    m.start()
    out = m.handle_request("uav1", proto.TaskRequest(request_id=1))
    assert isinstance(out[0][1], proto.Assignment)
    assert rig.kinds("allocator_error")


def test_allocator_idle_with_free_tasks_is_overridden(rig) -> None:
    """Issue 18: a UAV asking while free reachable tasks wait always gets one (the nearest)."""
    m = rig.mission("mapping")

    class Lazy:
        name = "lazy"

        def reset(self) -> None: ...

        def allocate(self, state):
            return np.full(state.n_uavs, IDLE)

    m.allocator = Lazy()
    m.set_online("uav1", True)
    m.start()
    out = m.handle_request("uav1", proto.TaskRequest(request_id=1))
    assert isinstance(out[0][1], proto.Assignment)
    here = m.graph.home_node("uav1")
    nearest = min(m.tasks.values(), key=lambda t: m.graph.distance(here, t.node))
    assert out[0][1].task == nearest.id
    (override,) = rig.kinds("allocator_override")
    assert override.data["task"] == nearest.id and "idle with free tasks" in override.data["reason"]


def test_unknown_reached_is_refused(rig) -> None:
    from gcs.mission import MissionInputError

    m = rig.mission("mapping")
    m.start()
    a = m.handle_request("uav1", proto.TaskRequest(request_id=1))[0][1]
    with pytest.raises(MissionInputError, match="not on assignment"):
        m.handle_reached("uav1", proto.Reached(assignment_id=a.assignment_id, node="H2"))
    with pytest.raises(MissionInputError, match="not one of uav2"):
        m.handle_reached("uav2", proto.Reached(assignment_id=a.assignment_id, node="T1"))


@pytest.mark.parametrize("allocator", ["reference", "greedy"])
def test_a_uav_that_never_connected_is_not_planned_for(rig, allocator: str) -> None:
    """One UAV of the two-UAV building flies alone: it is given every task, never told to wait for the other."""
    m = rig.mission("mapping", allocator)
    fleet = rig.fleet(m)
    m.set_online("uav1", True)
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.run(until=rig.clock.t + 600.0)
    done = Counter(e.data["task"] for e in rig.kinds("task_completed"))
    assert set(done) == set(m.tasks) and all(c == 1 for c in done.values())
    assert {e.uav_id for e in rig.kinds("task_completed")} == {"uav1"}
    assert [e for e in rig.kinds("uav_waiting") if e.uav_id == "uav1"] == []
    state, rows, _ = m._allocation_state(["uav1"])
    assert rows == ["uav1"] and state.n_uavs == 1


def test_uav_finished_is_logged_once_per_uav_however_often_a_finished_uav_asks(rig) -> None:
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    for u in m.uavs:
        fleet.request(u)
    while not rig.kinds("uav_finished") and m.state == MissionState.RUNNING:
        assert fleet.step(), "the fleet settled before any UAV finished"
    assert m.state == MissionState.RUNNING, "the first UAV to finish must leave the other one flying"
    first = rig.kinds("uav_finished")[0].uav_id
    for rid in range(3):  # parked, it keeps asking and is told mission_complete each time...
        answer = m.handle_request(first, proto.TaskRequest(request_id=100 + rid))
        assert isinstance(answer[0][1], proto.MissionComplete)
    fleet.run()
    assert m.state == MissionState.COMPLETED
    finished = Counter(e.uav_id for e in rig.kinds("uav_finished"))
    assert finished == dict.fromkeys(m.uavs, 1)  # ...but the event is logged once per UAV
    stored = Counter(e.uav_id for e in rig.store.events(m.id) if e.kind == "uav_finished")
    assert stored == finished


class OnlyFor:
    """An allocator that plans every task for one UAV and keeps the others idle."""

    name = "only-for"

    def __init__(self, uav: str) -> None:
        self.uav = uav

    def reset(self) -> None: ...

    def allocate(self, state):
        out = np.full(state.n_uavs, IDLE)
        free = np.flatnonzero(state.available())
        i = state.uav_ids.index(self.uav)
        if state.needs[i] and free.size:
            out[i] = free[0]
        return out


def test_an_idle_uav_waits_when_a_busy_one_reaches_the_free_task_first(sapience, sapience_graph, tmp_path) -> None:
    """The override gives way to the plan while another UAV would reach the task first.

    uav2 is given T12 beside T13; uav1 at H1 is 10 m from T13. Taking it over (the old
    rule) made the demo's mapping 35% slower, uav1 crossing the building for a task that
    uav2 reached 1 s later. Once uav2 is overdue by more than
    OVERDUE_S (it may be stuck), uav1 is given T13 after all.
    """
    from gcs.mission.replan import OVERDUE_S
    from tests.gcs.mission.conftest import Rig

    mapping = sapience.mission("mapping").model_copy(update={"tasks": ["T12", "T13"]})
    scenario = sapience.model_copy(update={"missions": [mapping]})
    rig = Rig(scenario, sapience_graph, tmp_path / "gcs.db")
    m = rig.mission("mapping")
    m.allocator = OnlyFor("uav2")
    for u in ("uav1", "uav2"):
        m.set_online(u, True)
    by_uav = dict(m.start())
    assert isinstance(by_uav["uav2"], proto.Assignment) and by_uav["uav2"].task == "T12"
    assert isinstance(by_uav["uav1"], proto.Idle), by_uav["uav1"]
    assert not rig.kinds("allocator_override")

    (_, wait), *_ = m.handle_request("uav1", proto.TaskRequest(request_id=2))  # uav2 is on its way
    assert isinstance(wait, proto.Idle), wait

    rig.clock.t = m.trajectories["uav2"].arrival + OVERDUE_S + 1.0
    (_, late), *_ = m.handle_request("uav1", proto.TaskRequest(request_id=3))
    assert isinstance(late, proto.Assignment) and late.task == "T13"
    (override,) = rig.kinds("allocator_override")
    assert override.data["task"] == "T13" and "idle with free tasks" in override.data["reason"]
