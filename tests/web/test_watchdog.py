"""The server's watchdog: a UAV under the battery floor is sent home and its task goes to the other."""

from __future__ import annotations

import json
import time

import pytest
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.web.conftest import Api
from tests.web.server_proc import UAV_TOKENS

pytestmark = pytest.mark.integration


def _link(server, uav: str):
    ws = connect(f"{server.ws_url}/ws/uav", open_timeout=5)
    ws.send(json.dumps({"type": "hello", "uav_id": uav, "token": UAV_TOKENS[uav], "version": proto.PROTOCOL_VERSION}))
    assert proto.parse_server_message(ws.recv(timeout=5)).type == "welcome"
    return ws


def _next(ws, kind: type, timeout: float = 10.0):
    end = time.time() + timeout
    while time.time() < end:
        msg = proto.parse_server_message(ws.recv(timeout=timeout))
        if isinstance(msg, kind):
            return msg
    raise AssertionError(f"no {kind.__name__}")


def test_low_battery_sends_home_and_reassigns(server, api: Api) -> None:
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    w1, w2 = _link(server, "uav1"), _link(server, "uav2")
    api.post(f"/api/missions/{mid}/start")
    a2 = _next(w2, proto.Assignment)
    _next(w1, proto.Assignment)
    if len(a2.path) > 2:  # fly one node out (not the goal), so the way home is a path
        w2.send(proto.encode(proto.Reached(assignment_id=a2.assignment_id, node=a2.path[1].node)))
    w2.send(proto.encode(proto.Telemetry(t=1.0, position=a2.path[0].position, battery=0.05, landed=False)))
    home = _next(w2, proto.ReturnHome | proto.Land)
    assert "battery 5%" in home.reason
    if isinstance(home, proto.ReturnHome):
        assert home.path[-1].node == "H2" and home.path[0].node == a2.path[1].node
    end = time.time() + 10
    while time.time() < end:
        m = api.get(f"/api/missions/{mid}").json()
        if any(t["id"] == a2.task and t["status"] == "pending" for t in m["tasks"]):
            break
        time.sleep(0.1)
    uav2 = {u["id"]: u for u in api.get(f"/api/missions/{mid}").json()["uavs"]}["uav2"]
    assert not uav2["active"] and "battery" in uav2["drop_reason"]
    kinds = [(e["kind"], e["uav_id"]) for e in api.get(f"/api/missions/{mid}/events").json()]
    assert ("uav_dropped", "uav2") in kinds and ("task_released", "uav2") in kinds
    api.post(f"/api/missions/{mid}/abort")
    w1.close()
    w2.close()
