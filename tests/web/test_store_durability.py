"""The store's writer thread keeps the durability contract: nothing acknowledged is lost to a SIGKILL.

The real server (``coopsar serve`` subprocess) is killed the moment an acknowledgement
arrives (an assignment on a drone link, an HTTP answer); the restarted server must know
what was acknowledged (the same assignment in the UAV's welcome, the mission in history).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from websockets.sync.client import ClientConnection, connect

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from tests.web.server_proc import UAV_TOKENS, ServerProcess, write_config

pytestmark = pytest.mark.integration


def _link(srv: ServerProcess, uav: str) -> tuple[ClientConnection, proto.Welcome]:
    ws = connect(srv.ws, open_timeout=10)
    ws.send(json.dumps({"type": "hello", "uav_id": uav, "token": UAV_TOKENS[uav], "version": proto.PROTOCOL_VERSION}))
    welcome = proto.parse_server_message(ws.recv(timeout=10))
    assert isinstance(welcome, proto.Welcome), welcome
    return ws, welcome


def _next(ws: ClientConnection, kind: type, timeout: float = 15.0):
    end = time.time() + timeout
    while time.time() < end:
        msg = proto.parse_server_message(ws.recv(timeout=timeout))
        if isinstance(msg, kind):
            return msg
    raise AssertionError(f"no {kind.__name__}")


def _wait(check, timeout: float = 15.0, what: str = "condition"):
    end = time.time() + timeout
    while time.time() < end:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_assignments_and_answers_acknowledged_survive_a_sigkill(tmp_path: Path, sapience: Scenario) -> None:
    cfg = write_config(tmp_path / "settings.json", link_timeout_s=30.0)
    srv = ServerProcess(cfg).start()
    srv2 = ServerProcess(cfg, port=srv.port)
    links: list[ClientConnection] = []
    try:
        g = WaypointGraph(sapience)
        for u in sapience.uavs:
            ws, _ = _link(srv, u.id)
            links.append(ws)
            home = tuple(float(v) for v in g.position(g.home_node(u.id)))
            ws.send(proto.encode(proto.Telemetry(t=1.0, position=home, landed=True, battery=0.9)))
        mid = srv.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
        _wait(lambda: srv.get(f"/api/missions/{mid}/preflight").json()["ok"], what="preflight")
        assert srv.post(f"/api/missions/{mid}/start").status_code == 200
        got = {u.id: _next(ws, proto.Assignment) for u, ws in zip(sapience.uavs, links, strict=True)}
        srv.kill()  # at once: the assignments were the last acknowledgements
        for ws in links:
            ws.close()
        links.clear()
        srv2.start()
        assert srv2.get(f"/api/missions/{mid}").json()["state"] == "running"
        for u in sapience.uavs:
            ws, welcome = _link(srv2, u.id)
            links.append(ws)
            assert welcome.mission_id == mid
            assert welcome.assignment is not None, f"{u.id}'s acknowledged assignment was lost"
            assert welcome.assignment.assignment_id == got[u.id].assignment_id
            assert welcome.assignment.task == got[u.id].task
        stored = {e["data"]["assignment_id"] for e in srv2.get(f"/api/missions/{mid}/events?kind=assignment").json()}
        assert {a.assignment_id for a in got.values()} <= stored
    finally:
        for ws in links:
            ws.close()
        srv.kill()
        srv2.stop()


def test_an_http_answer_means_the_change_is_on_disk(tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "settings.json")
    srv = ServerProcess(cfg).start()
    srv2 = ServerProcess(cfg, port=srv.port)
    try:
        made = [srv.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"] for _ in range(5)]
        srv.kill()  # right after the last answer
        srv2.start()
        history = {m["id"] for m in srv2.get("/api/missions/history").json()}
        assert set(made) <= history, f"answered but lost: {set(made) - history}"
    finally:
        srv.kill()
        srv2.stop()
