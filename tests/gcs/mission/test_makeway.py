"""Making way in a stand-off: the yielding UAV is sent to the nearest node clear of the other's route."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.mission.makeway import make_way
from tests.gcs.mission.conftest import Rig

CLEAR = 0.9


@pytest.fixture
def sap_rig(sapience: Scenario, sapience_graph: WaypointGraph, tmp_path: Path) -> Rig:
    return Rig(sapience, sapience_graph, tmp_path / "gcs.db")


def _started(rig: Rig):
    m = rig.mission("mapping")
    rig.fleet(m).connect_all()
    return m, dict(m.start())


def _seg_dist(p, a, b) -> float:
    p, a, b = (np.asarray(x, dtype=float)[:2] for x in (p, a, b))
    ab = b - a
    s = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * ab)))


def test_the_yielder_backs_out_to_a_node_clear_of_the_others_route_and_its_task_returns(sap_rig: Rig) -> None:
    m, _first = _started(sap_rig)
    a1, a2 = m.current("uav1"), m.current("uav2")
    assert a1 is not None and a2 is not None and a1.task is not None
    # uav1 is a third of the way along its first leg and uav2 hangs at the leg's end, head-on
    g = m.graph
    start, end = g.position(a1.nodes[0]), g.position(a1.nodes[1])
    here = tuple(start + (end - start) / 3)
    there = end.copy()
    out = make_way(m, "uav1", here, "uav2", tuple(there), CLEAR)
    ((uid, msg),) = out
    assert uid == "uav1" and isinstance(msg, proto.Assignment) and msg.kind == "return"
    path = [p.node for p in msg.path]
    assert path[0] == m.uavs["uav1"].node
    goal = g.position(path[-1])
    route = [there] + [g.position(n) for n in a2.nodes[1:] if n not in a2.reached]
    assert all(_seg_dist(goal, a, b) >= CLEAR for a, b in itertools.pairwise(route))
    legs = [here, *(g.position(n) for n in path)]
    assert all(_seg_dist(there, a, b) >= CLEAR for a, b in itertools.pairwise(legs))
    assert path == [n for n in (p.node for p in msg.path)] and sap_rig.kinds("conflict_unresolved") == []
    assert a1.status == "cancelled" and m.tasks[a1.task].status == "pending"
    assert m.current("uav1").method == "make-way" and m.uavs["uav1"].phase == "returning"
    (ev,) = sap_rig.kinds("make_way")
    assert ev.uav_id == "uav1" and ev.data["other"] == "uav2" and ev.data["released"] == [a1.task]
    assert m.current("uav2") is a2  # the other flies on untouched


def test_no_refuge_changes_nothing(sap_rig: Rig) -> None:
    m, _ = _started(sap_rig)
    a1 = m.current("uav1")
    assert make_way(m, "uav1", (1.0, 1.0, 1.0), "uav2", (0.0, 0.0, 1.0), clearance=1000.0) == []
    assert m.current("uav1") is a1 and a1.status == "open" and sap_rig.kinds("make_way") == []
