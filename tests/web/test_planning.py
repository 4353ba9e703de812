"""The real server on ``auto``: missions planned by the worker off the event loop, methods reported (issue 22).

A ``coopsar serve`` process with ``auto@0.5`` as its default allocator and time costs; two
scripted websocket UAVs fly the demo building's mapping mission. The mission must
complete with every task once, each assignment naming the planner stage that chose it
(in the report, the mission's UAV entries and the ``assignment`` events), and the planner
load probe used by ``coopsar bench server --plan-every`` must plan and refuse bad sizes.
"""

from __future__ import annotations

import asyncio
import shutil
import time
from collections import Counter

import httpx
import pytest

from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, shipped_scenario
from tests.web.server_proc import OPERATOR, UAV_TOKENS, ServerProcess, write_config
from tests.web.test_integration import run_async
from web.fleet import ScriptedUav, UavScript

pytestmark = pytest.mark.integration

SCALE = 20.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("plan")
    scen = tmp / "demo.json"
    shutil.copy(shipped_scenario("demo"), scen)
    cfg = write_config(
        tmp / "settings.json", time_scale=SCALE, scenario=str(scen), default_allocator="auto@0.5", cost_model="time"
    )
    srv = ServerProcess(cfg).start()
    yield srv
    srv.stop()


def start_worker(server: ServerProcess, **body: object) -> httpx.Response:
    """A probe that first waits for the planner worker (loading torch and the GAT can take a while under load)."""
    return httpx.post(
        server.url + "/api/planner/probe",
        json={"wait_ready_s": 240, **body},
        headers={"Authorization": f"Bearer {OPERATOR}"},
        timeout=300,
    )


def test_planner_probe_plans_and_refuses_bad_sizes(server: ServerProcess) -> None:
    r = start_worker(server, uavs=3, tasks=12, deadline_s=0.3)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] in ("complete", "deadline") and body["method"] and body["makespan"] > 0
    bad = server.post("/api/planner/probe", {"uavs": 0, "tasks": 12})
    assert bad.status_code == 422 and "uavs" in bad.text
    assert server.post("/api/planner/probe", {"uavs": 2, "tasks": 5000}).status_code == 422


def test_auto_mission_completes_with_the_method_of_each_assignment(server: ServerProcess) -> None:
    # the worker is started by the probe (loading the GAT takes a while on a loaded box)
    assert start_worker(server, uavs=1, tasks=2).status_code == 200
    scenario = load_scenario(shipped_scenario("demo"))
    g = WaypointGraph(scenario)
    uavs = []
    for u in scenario.uavs:
        home = g.home_node(u.id)
        pos = tuple(float(v) for v in g.position(home))
        uavs.append(ScriptedUav(server.ws, u.id, UAV_TOKENS[u.id], pos, UavScript(time_scale=SCALE, start_node=home)))

    async def go() -> tuple[str, dict]:
        runs = [asyncio.create_task(u.run()) for u in uavs]
        await asyncio.wait_for(asyncio.gather(*(u.connected.wait() for u in uavs)), 10)
        r = await asyncio.to_thread(server.post, "/api/missions", {"mission": "mapping"})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        assert r.json()["allocator"] == "auto@0.5"
        assert (await asyncio.to_thread(server.post, f"/api/missions/{mid}/start")).status_code == 200
        end = time.time() + 120
        state = ""
        while time.time() < end and state not in ("completed", "aborted"):
            await asyncio.sleep(0.2)
            state = (await asyncio.to_thread(server.get, f"/api/missions/{mid}")).json()["state"]
        report = (await asyncio.to_thread(server.get, f"/api/missions/{mid}/report")).json()
        for u in uavs:
            await u.stop()
        await asyncio.gather(*runs, return_exceptions=True)
        return mid, report

    mid, report = run_async(go())
    assert report["state"] == "completed", report
    assert report["cost_model"] == "time"
    n_tasks = report["total"]
    assert n_tasks == len(scenario.task_ids()) and report["done"] == n_tasks
    assert sum(report["methods"].values()) == n_tasks
    assert not [m for m in report["methods"] if m.startswith("fallback")], report["methods"]
    assert all(u["method"] for u in report["uavs"])
    events = server.get(f"/api/missions/{mid}/events", params={"limit": 1000}).json()
    kinds = Counter(e["kind"] for e in events)
    assert kinds["plan_ready"] >= 1 and kinds["planner_fallback"] == 0
    given = [e for e in events if e["kind"] == "assignment" and e["data"].get("task")]
    assert len(given) == n_tasks and all(e["data"]["method"] for e in given)
