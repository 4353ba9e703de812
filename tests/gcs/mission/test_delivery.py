"""Delivery mission on sapience: 8 deliveries, synchronised final landings, the paper's hold."""

from __future__ import annotations

from collections import Counter

import numpy as np

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import parse_scenario
from gcs.allocation.base import IDLE
from gcs.mission import MissionState
from gcs.mission.delivery import delivery_tasks
from tests.gcs.mission.conftest import Rig


def test_delivery_task_list(sapience) -> None:
    tasks = delivery_tasks(sapience.mission("delivery"))
    assert len(tasks) == 8
    sync = [t for t in tasks if t.sync]
    assert len(sync) == 2 and len({t.node for t in sync}) == 2
    assert tasks[-2:] == sync
    assert Counter(t.node for t in tasks) == {"D1": 3, "D2": 2, "D3": 3}


def run_delivery(rig):
    m = rig.mission("delivery")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    fleet.run()
    return m, fleet


def test_eight_deliveries_with_synchronised_landing(rig) -> None:
    m, fleet = run_delivery(rig)
    for log in fleet.log.values():
        assert log.errors == []
        assert log.complete
    done = rig.kinds("delivery_completed")
    assert len(done) == 8
    assert Counter(e.data["task"] for e in done).most_common(1)[0][1] == 1
    sync = rig.kinds("sync_land")
    assert len(sync) == 1 and sorted(sync[0].data["uavs"]) == ["uav1", "uav2"]
    lands = [fleet.log[u].lands for u in ("uav1", "uav2")]
    assert all(len(x) == 1 for x in lands)
    assert lands[0][0].issued_at == lands[1][0].issued_at
    assert lands[0][0].sync_id == lands[1][0].sync_id
    assert m.state == MissionState.COMPLETED
    assert rig.kinds("conflict_unresolved") == []


def test_first_ready_uav_is_held(rig) -> None:
    _, fleet = run_delivery(rig)
    ready = rig.kinds("uav_ready")
    assert len(ready) == 2
    first = ready[0].uav_id
    assert "hold" in fleet.log[first].messages
    t_land = rig.kinds("sync_land")[0].t
    assert ready[0].t < t_land and ready[1].t == t_land


class FirstFree:
    """Sends every UAV that asks to the first free delivery: both to D1 at the start."""

    name = "first_free"

    def reset(self) -> None: ...

    def allocate(self, state):
        out = np.full(state.n_uavs, IDLE)
        free = list(np.flatnonzero(state.available()))
        for i in np.flatnonzero(state.needs):
            if free:
                out[i] = free.pop(0)
        return out


def test_shared_point_conflict_holds_the_second_uav(sapience, tmp_path) -> None:
    data = sapience.model_dump(mode="json")
    data["missions"][1]["points"][0]["land_duration_s"] = 20.0  # uav1 still on D1 when uav2 would arrive
    scenario = parse_scenario(data)
    rig = Rig(scenario, WaypointGraph(scenario), tmp_path / "hold.db")
    m = rig.mission("delivery")
    m.allocator = FirstFree()
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    fleet.run()
    first = [e for e in rig.kinds("task_assigned")][:2]
    assert [e.data["node"] for e in first] == ["D1", "D1"]
    detected = rig.kinds("conflict_detected")
    resolved = rig.kinds("conflict_resolved")
    assert detected and resolved, "two UAVs sent to one delivery point must be deconflicted"
    assert resolved[0].data["how"] == "hold" and resolved[0].data["hold_s"] > 0
    # The held UAV reaches D1 only after the first has landed, delivered and left.
    done_first = rig.kinds("delivery_completed")[0]
    second = first[1].uav_id
    arrive = next(e.t for e in rig.kinds("node_reached") if e.uav_id == second and e.data["node"] == "D1")
    assert arrive > done_first.t
    assert len(rig.kinds("delivery_completed")) == 8 and m.state == MissionState.COMPLETED
    assert rig.kinds("conflict_unresolved") == []


def test_sync_degrades_when_peer_drops(rig) -> None:
    m = rig.mission("delivery")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    fleet.request("uav1")
    fleet.request("uav2")
    for _ in range(20000):
        if rig.kinds("uav_ready") or not fleet.step():
            break
    assert rig.kinds("uav_ready")
    waiting = rig.kinds("uav_ready")[0].uav_id
    other = "uav2" if waiting == "uav1" else "uav1"
    fleet.offline.add(other)
    m.set_online(other, False)
    fleet.deliver(m.drop(other, "link lost"))
    fleet.run()
    assert len(rig.kinds("delivery_completed")) == 8
    assert rig.kinds("sync_degraded") or len(rig.kinds("sync_land")) >= 1
    assert m.state == MissionState.COMPLETED


def test_ready_on_unsynchronised_delivery_refused(rig) -> None:
    import pytest

    from gcs.mission import MissionInputError

    m = rig.mission("delivery")
    m.start()
    a = m.handle_request("uav1", proto.TaskRequest(request_id=1))[0][1]
    assert a.on_arrival == "land"
    with pytest.raises(MissionInputError, match="not synchronised"):
        m.handle_ready("uav1", proto.Ready(assignment_id=a.assignment_id, node=a.path[-1].node))


def test_ready_uav_waits_for_a_peer_that_is_landed_at_another_delivery(rig) -> None:
    m = rig.mission("delivery")
    plain = [t for t in m.tasks.values() if not t.sync]
    for t in plain[:-1]:
        t.status = "done"
    m.start()
    a2 = m.handle_request("uav2", proto.TaskRequest(request_id=1))[0][1]
    assert a2.task == plain[-1].id
    m.handle_reached("uav2", proto.Reached(assignment_id=a2.assignment_id, node=a2.path[-1].node))
    assert m.uavs["uav2"].phase == "landing"
    a1 = m.handle_request("uav1", proto.TaskRequest(request_id=2))[0][1]
    assert a1.on_arrival == "ready"
    out = m.handle_ready("uav1", proto.Ready(assignment_id=a1.assignment_id, node=a1.path[-1].node))
    assert [type(msg) for _, msg in out] == [proto.Hold]
    assert rig.kinds("sync_land") == []
