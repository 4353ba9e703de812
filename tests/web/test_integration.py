"""The real server (a ``coopsar serve`` subprocess) with two scripted websocket UAVs on sapience."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import pytest

from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from tests.web.server_proc import UAV_TOKENS, ServerProcess, write_config
from web.fleet import ScriptedUav, UavScript, land_messages

pytestmark = pytest.mark.integration


T = TypeVar("T")


def run_async(coro: Coroutine[Any, Any, T]) -> T:
    """Run a coroutine on a fresh loop in its own thread and return its result.

    Another test may hold this thread's loop: the browser suite's session-wide Playwright
    keeps one running on the main thread, where ``asyncio.run()`` refuses to start another.
    """
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result()


SCALE = 80.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    cfg = write_config(tmp_path_factory.mktemp("srv") / "settings.json", time_scale=SCALE)
    srv = ServerProcess(cfg).start()
    yield srv
    srv.stop()


def fleet(srv: ServerProcess, scenario: Scenario, **script) -> list[ScriptedUav]:
    g = WaypointGraph(scenario)
    out = []
    for u in scenario.uavs:
        home = g.home_node(u.id)
        pos = tuple(float(v) for v in g.position(home))
        out.append(
            ScriptedUav(srv.ws, u.id, UAV_TOKENS[u.id], pos, UavScript(time_scale=SCALE, start_node=home, **script))
        )
    return out


async def until_done(srv: ServerProcess, mission_id: str, timeout: float) -> None:
    """Poll the mission state without blocking the UAVs' event loop."""
    end = time.time() + timeout
    while time.time() < end:
        r = await asyncio.to_thread(srv.get, f"/api/missions/{mission_id}")
        if r.json()["state"] in ("completed", "aborted"):
            return
        await asyncio.sleep(0.1)


async def fly(srv: ServerProcess, uavs: list[ScriptedUav], mission_id: str, timeout: float = 40.0) -> None:
    runs = [asyncio.create_task(u.run()) for u in uavs]
    await asyncio.wait_for(asyncio.gather(*(u.connected.wait() for u in uavs)), 10)
    started = await asyncio.to_thread(srv.post, f"/api/missions/{mission_id}/start")
    assert started.status_code == 200
    await until_done(srv, mission_id, timeout)
    for u in uavs:
        await u.stop()
    await asyncio.gather(*runs, return_exceptions=True)
    await asyncio.sleep(0.3)


def explain(srv: ServerProcess, mission_id: str, uavs: list[ScriptedUav]) -> str:
    evs = srv.get(f"/api/missions/{mission_id}/events", params={"limit": 10000}).json()
    tail = [(round(e["t"], 2), e["kind"], e["uav_id"], e["data"]) for e in evs][-40:]
    return f"events: {tail}\nuav errors: {[(u.uav_id, u.errors) for u in uavs]}"


def events(srv: ServerProcess, mission_id: str, kind: str) -> list[dict]:
    return srv.get(f"/api/missions/{mission_id}/events", params={"kind": kind, "limit": 10000}).json()


def test_mapping_visits_every_task_once(server: ServerProcess, sapience: Scenario) -> None:
    m = server.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()
    uavs = fleet(server, sapience)
    run_async(fly(server, uavs, m["id"]))
    report = server.get(f"/api/missions/{m['id']}/report").json()
    assert report["state"] == "completed", explain(server, m["id"], uavs)
    done = Counter(e["data"]["task"] for e in events(server, m["id"], "task_completed"))
    assert set(done) == set(sapience.mission("mapping").tasks)
    assert set(done.values()) == {1}
    assert report["conflicts_unresolved"] == 0
    assert all(not u.errors for u in uavs), [u.errors for u in uavs]
    for u in uavs:
        assert u.node == WaypointGraph(sapience).home_node(u.uav_id)
    assert sum(len(v["tasks_done"]) for v in report["per_uav"].values()) == 13


def test_delivery_eight_with_synchronised_landing(server: ServerProcess, sapience: Scenario) -> None:
    m = server.post("/api/missions", {"mission": "delivery", "allocator": "greedy"}).json()
    uavs = fleet(server, sapience)
    run_async(fly(server, uavs, m["id"], timeout=60))
    report = server.get(f"/api/missions/{m['id']}/report").json()
    assert report["state"] == "completed", explain(server, m["id"], uavs)
    assert len(events(server, m["id"], "delivery_completed")) == 8
    sync = events(server, m["id"], "sync_land")
    assert len(sync) == 1 and sorted(sync[0]["data"]["uavs"]) == ["uav1", "uav2"]
    lands = land_messages(uavs)
    assert len(lands) == 2 and {u for u, _, _ in lands} == {"uav1", "uav2"}
    (_, t1, l1), (_, t2, l2) = lands
    assert l1.issued_at == l2.issued_at and l1.sync_id == l2.sync_id
    # Same issued_at is the server's "same instant"; arrival also depends on this loaded test machine.
    assert abs(t1 - t2) < 0.5, f"landing commands arrived {abs(t1 - t2) * 1000:.0f} ms apart"
    ready = events(server, m["id"], "uav_ready")
    assert len(ready) == 2 and ready[0]["t"] <= sync[0]["data"]["issued_at"]
    assert all(not u.errors for u in uavs)


def test_dropped_uav_tasks_finished_by_the_other(server: ServerProcess, sapience: Scenario) -> None:
    m = server.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()
    uavs = fleet(server, sapience)

    async def scenario() -> None:
        runs = [asyncio.create_task(u.run()) for u in uavs]
        await asyncio.wait_for(asyncio.gather(*(u.connected.wait() for u in uavs)), 10)
        await asyncio.to_thread(server.post, f"/api/missions/{m['id']}/start")
        while len(uavs[1].reached) < 2:
            await asyncio.sleep(0.02)
        await uavs[1].stop()  # uav2's link goes silent mid-mission
        await until_done(server, m["id"], 40)
        await uavs[0].stop()
        await asyncio.gather(*runs, return_exceptions=True)

    run_async(scenario())
    report = server.get(f"/api/missions/{m['id']}/report").json()
    assert report["state"] == "completed", explain(server, m["id"], uavs)
    drops = events(server, m["id"], "uav_dropped")
    assert [d["uav_id"] for d in drops] == ["uav2"] and "link lost" in drops[0]["data"]["reason"]
    released = [e["data"]["task"] for e in events(server, m["id"], "task_released")]
    assert released, "uav2 held a task when it dropped"
    done = events(server, m["id"], "task_completed")
    by_task = Counter(e["data"]["task"] for e in done)
    assert set(by_task) == set(sapience.mission("mapping").tasks) and set(by_task.values()) == {1}
    assert all(e["uav_id"] == "uav1" for e in done if e["data"]["task"] in released)


def map_points(srv: ServerProcess, mission_id: str) -> tuple[int, int]:
    """The mission's live map: (point count, scans stored) over every UAV."""
    r = srv.get(f"/api/maps/{mission_id}")
    if r.status_code == 404:
        return 0, 0
    info = r.json()
    return info["points"], sum(u["scans"] for u in info["uavs"].values())


async def drained(uavs: list[ScriptedUav], timeout: float = 20.0) -> None:
    """Stop new scans and wait until every scan sent so far is acknowledged."""
    for u in uavs:
        u.scanning = False
    end = time.time() + timeout
    while any(u.scans_pending for u in uavs) and time.time() < end:
        await asyncio.sleep(0.05)
    assert not any(u.scans_pending for u in uavs), [u.scans_pending for u in uavs]


def test_restart_mid_mission_resumes(tmp_path: Path, sapience: Scenario) -> None:
    """SIGKILL mid-mission with the default link timeout: the mission and its map come back."""
    cfg = write_config(tmp_path / "settings.json", time_scale=SCALE, link_timeout_s=None)
    srv = ServerProcess(cfg).start()
    port = srv.port
    m = srv.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()
    uavs = fleet(srv, sapience, scan_hz=20.0)
    srv2 = ServerProcess(cfg, port=port)
    seen: dict[str, tuple[int, int]] = {}

    async def scenario() -> None:
        runs = [asyncio.create_task(u.run()) for u in uavs]
        await asyncio.wait_for(asyncio.gather(*(u.connected.wait() for u in uavs)), 10)
        await asyncio.to_thread(srv.post, f"/api/missions/{m['id']}/start")
        while sum(1 for u in uavs for _, n in u.reached if n.startswith("T")) < 4:
            await asyncio.sleep(0.02)
        await drained(uavs)
        seen["before"] = await asyncio.to_thread(map_points, srv, m["id"])
        srv.kill()
        await asyncio.to_thread(srv2.start)
        seen["after"] = await asyncio.to_thread(map_points, srv2, m["id"])
        for u in uavs:
            u.scanning = True
        await until_done(srv2, m["id"], 60)
        await drained(uavs)
        seen["end"] = await asyncio.to_thread(map_points, srv2, m["id"])
        seen["between"] = await asyncio.to_thread(map_points, srv2, "unassigned")  # sent after the mission ended
        for u in uavs:
            await u.stop()
        await asyncio.gather(*runs, return_exceptions=True)

    try:
        run_async(scenario())
        report = srv2.get(f"/api/missions/{m['id']}/report").json()
        assert report["state"] == "completed", explain(srv2, m["id"], uavs)
        assert events(srv2, m["id"], "mission_restored")
        done = Counter(e["data"]["task"] for e in events(srv2, m["id"], "task_completed"))
        assert set(done) == set(sapience.mission("mapping").tasks)
        assert set(done.values()) == {1}, done
        assert all(u.welcomes >= 2 for u in uavs), "both UAVs reconnect to the restarted server"
        assert not events(srv2, m["id"], "uav_dropped"), "nobody is dropped by the default 5 s link timeout"
        (p_before, s_before), (p_after, s_after), (p_end, s_end) = seen["before"], seen["after"], seen["end"]
        assert p_before > 0 and s_before > 0
        assert (p_after, s_after) == (p_before, s_before), "the map is rebuilt from disk after the SIGKILL"
        assert p_end > p_before
        acked = sum(len(u.scans_acked) for u in uavs)
        stored = s_end + seen["between"][1]
        assert stored == acked, f"{stored} scans stored, {acked} acknowledged"
        assert all(not u.errors for u in uavs), [u.errors for u in uavs]
    finally:
        srv.kill()
        srv2.stop()
