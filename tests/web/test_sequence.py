"""Missions back to back on the real server: created through the REST API the dashboard uses (issue 19).

Two scripted websocket UAVs fly the demo building's mapping mission, which ends with them
swapped (uav1 lands at HB, uav2 at HA); a second mapping mission and then a delivery are
created and started over REST. Each must plan from where the UAVs are, finish every task
exactly once, and no reported pose may leave the arena.
"""

from __future__ import annotations

import asyncio
import functools
import math
import shutil
import time
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, shipped_scenario
from tests.web.server_proc import UAV_TOKENS, ServerProcess, write_config
from tests.web.test_integration import run_async
from web.fleet import ScriptedUav, UavScript
from web.runtime import locate_node

pytestmark = pytest.mark.integration

SCALE = 40.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("seq")
    scen = tmp / "demo.json"
    shutil.copy(shipped_scenario("demo"), scen)
    srv = ServerProcess(write_config(tmp / "settings.json", time_scale=SCALE, scenario=str(scen))).start()
    yield srv
    srv.stop()


async def _mission(srv: ServerProcess, uavs: list[ScriptedUav], spec: str, timeout: float = 60.0) -> str:
    r = await asyncio.to_thread(srv.post, "/api/missions", {"mission": spec})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    n = {u.uav_id: len(u.received) for u in uavs}
    assert (await asyncio.to_thread(srv.post, f"/api/missions/{mid}/start")).status_code == 200
    end = time.time() + timeout
    while time.time() < end:
        state = (await asyncio.to_thread(srv.get, f"/api/missions/{mid}")).json()["state"]
        if state in ("completed", "aborted"):
            break
        await asyncio.sleep(0.1)
    await asyncio.sleep(0.3)
    for u in uavs:
        u.first = next((x.msg for x in u.received[n[u.uav_id] :] if isinstance(x.msg, proto.Assignment)), None)
    return mid


def test_missions_back_to_back_plan_from_where_the_uavs_are(server: ServerProcess) -> None:
    scenario = load_scenario(shipped_scenario("demo"))
    g = WaypointGraph(scenario)
    uavs = []
    for u in scenario.uavs:
        home = g.home_node(u.id)
        pos = tuple(float(v) for v in g.position(home))
        uavs.append(ScriptedUav(server.ws, u.id, UAV_TOKENS[u.id], pos, UavScript(time_scale=SCALE, start_node=home)))
    firsts: dict[str, dict[str, str]] = {}

    async def go() -> list[str]:
        runs = [asyncio.create_task(u.run()) for u in uavs]
        await asyncio.wait_for(asyncio.gather(*(u.connected.wait() for u in uavs)), 10)
        mids = []
        for spec in ("mapping", "mapping", "delivery"):
            mids.append(await _mission(server, uavs, spec))
            firsts[mids[-1]] = {u.uav_id: u.first.path[0].node for u in uavs if u.first is not None}
        for u in uavs:
            await u.stop()
        await asyncio.gather(*runs, return_exceptions=True)
        return mids

    result: list[list[str]] = []
    run_async(_collect(go, result))
    m1, m2, m3 = result[0]
    for mid in (m1, m2, m3):
        rep = server.get(f"/api/missions/{mid}/report").json()
        assert rep["state"] == "completed", rep
        evs = server.get(f"/api/missions/{mid}/events", params={"kind": "task_completed", "limit": 10000}).json()
        assert set(Counter(e["data"]["task"] for e in evs).values()) == {1}
        assert len(evs) == rep["total"]
    assert firsts[m1] == {"uav1": "HA", "uav2": "HB"}
    assert firsts[m2] == {"uav1": "HB", "uav2": "HA"}, "mission 2 must start where mission 1 left the UAVs"
    created = server.get(f"/api/missions/{m3}/events", params={"kind": "mission_created"}).json()
    assert created[0]["data"]["start_nodes"] == {"uav1": "HB", "uav2": "HA"}  # mapping ends uav1 at HB, uav2 at HA
    assert firsts[m3] == {"uav1": "HB", "uav2": "HA"}
    alerts = server.get("/api/events", params={"kind": "pose_out_of_arena"}).json()
    assert alerts == []


async def _collect(fn, out: list) -> None:
    out.append(await fn())


def test_locate_node_prefers_the_reported_node_then_the_nearest() -> None:
    scenario = load_scenario(shipped_scenario("demo"))
    g = WaypointGraph(scenario)
    assert locate_node(g, (9.2, 3.0, 0.0)) == "HB"  # landed below HB
    assert locate_node(g, (9.1, 3.1, 0.02), hint="HB") == "HB"
    assert locate_node(g, (2.0, 1.1, 1.0), hint="HB") == "T1"  # the hint is metres away: the position wins
    assert locate_node(g, (3.5, 2.7, 1.0)) == "T7"


@functools.cache
def _sapience_graph() -> WaypointGraph:
    return WaypointGraph(load_scenario(shipped_scenario("sapience")))


def _nearest_by_rule(g: WaypointGraph, p: tuple[float, float, float]) -> str:
    """locate_node's rule written out node by node: horizontally nearest within 0.5 m, then
    the vertically nearest, then the horizontally nearest, then the first in the graph."""
    dh = [math.hypot(q[0] - p[0], q[1] - p[1]) for q in (g.position(n) for n in g.ids)]
    near = [i for i, d in enumerate(dh) if d <= min(dh) + 0.5]
    return g.ids[min(near, key=lambda i: (abs(float(g.position(g.ids[i])[2]) - p[2]), dh[i]))]


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-1.0, 12.0),
    y=st.floats(-1.0, 8.0),
    z=st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.2]),  # node heights and between them: ties in z
)
def test_locate_node_is_its_rule_written_node_by_node(x: float, y: float, z: float) -> None:
    g = _sapience_graph()
    assert locate_node(g, (x, y, z)) == _nearest_by_rule(g, (x, y, z))
