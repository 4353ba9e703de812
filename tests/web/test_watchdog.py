"""The server's watchdogs.

A UAV under the battery floor is sent home and its task goes to the other; each alert of
issue 19 (pose outside the arena, no progress, tick overruns, a silent link, a scan buffer
overflow) is raised once, with its severity, by a real server over real websockets.
"""

from __future__ import annotations

import time

import pytest

from coopsar import protocol as proto
from tests.web.conftest import Api, make_settings
from tests.web.uav_ws import next_message as _next
from tests.web.uav_ws import uav_link as _link
from web.server import BackgroundServer

pytestmark = pytest.mark.integration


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


# --------------------------------------------------------------------------- issue 19 alerts
@pytest.fixture(scope="module")
def fast(tmp_path_factory: pytest.TempPathFactory):
    """A server whose watchdogs trip fast: 1 s without progress, 0.8 s of silence."""
    settings = make_settings(
        tmp_path_factory.mktemp("watch"), progress_timeout_s=1.0, silent_link_s=0.8, link_timeout_s=30.0
    )
    with BackgroundServer(settings) as srv:
        yield srv


def _alerts(api: Api, kind: str, uav: str | None = None, timeout: float = 8.0, count: int = 1) -> list[dict]:
    """The stored events of one kind (waiting up to ``timeout`` for ``count`` of them)."""
    end = time.time() + timeout
    while True:
        evs = [e for e in api.get("/api/events", params={"kind": kind, "limit": 10000}).json()]
        evs = [e for e in evs if uav is None or e["uav_id"] == uav]
        if len(evs) >= count or time.time() > end:
            return evs
        time.sleep(0.1)


def _telemetry(ws, position, t: float = 1.0) -> None:
    ws.send(proto.encode(proto.Telemetry(t=t, position=position, landed=False)))


def test_pose_outside_the_arena_is_a_critical_alert_raised_once(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav1")
    try:
        _telemetry(ws, (1.0, 1.0, 1.0))
        for k in range(3):  # the 55 m height estimate, reported three times
            _telemetry(ws, (1.0, 1.0, 55.0), t=2.0 + k)
        (out,) = _alerts(api, "pose_out_of_arena", "uav1")
        assert out["severity"] == "critical"
        assert out["data"]["position"] == [1.0, 1.0, 55.0] and "z 55.00" in out["data"]["reason"]
        for k in range(4):  # an estimate sitting at the margin (z -0.5 +- 0.05) does not flap out and in
            _telemetry(ws, (1.0, 1.0, -0.45 - 0.1 * (k % 2)), t=6.0 + k)
        time.sleep(0.3)
        assert _alerts(api, "pose_in_arena", "uav1", timeout=0) == []
        _telemetry(ws, (1.0, 1.0, 1.2), t=10.0)
        (back,) = _alerts(api, "pose_in_arena", "uav1")
        assert back["severity"] == "info"
        assert len(_alerts(api, "pose_out_of_arena", "uav1", timeout=0.5)) == 1
    finally:
        ws.close()


def test_no_progress_while_holding_an_assignment(fast) -> None:
    api = Api(fast)
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    ws = _link(fast, "uav2")
    try:
        assert api.post(f"/api/missions/{mid}/start").status_code == 200
        a = _next(ws, proto.Assignment)
        end = time.time() + 8.0
        stalled: list[dict] = []
        while time.time() < end and not stalled:  # alive (telemetry) but not moving on
            _telemetry(ws, a.path[0].position)
            time.sleep(0.2)
            stalled = [e for e in api.get(f"/api/missions/{mid}/events", params={"kind": "no_progress"}).json()]
        assert stalled, "no no_progress alert within 8 s (limit 1 s)"
        e = stalled[0]
        assert e["severity"] == "warning" and e["uav_id"] == "uav2"
        assert e["data"]["assignment_id"] == a.assignment_id and e["data"]["idle_s"] > 1.0
    finally:
        api.post(f"/api/missions/{mid}/abort")
        ws.close()


def test_tick_overruns_reported_by_the_agent_are_alerts(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav1")
    try:
        for n in (2, 2, 5):  # cumulative counts: the repeat raises nothing
            ws.send(proto.encode(proto.Health(t=float(n), tick_overruns=n, tick_max_ms=820.0)))
        evs = _alerts(api, "tick_overrun", "uav1", count=2)
        assert [(e["data"]["new"], e["data"]["total"]) for e in evs][-2:] == [(2, 2), (3, 5)]
        assert {e["severity"] for e in evs} == {"warning"}
        assert evs[-1]["data"]["tick_max_ms"] == 820.0
    finally:
        ws.close()


def test_scan_buffer_overflow_is_an_alert(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav2")
    try:
        ws.send(proto.encode(proto.Health(t=1.0, scans_dropped=7)))
        (e,) = _alerts(api, "scan_buffer_overflow", "uav2")
        assert e["severity"] == "warning" and e["data"]["new"] == 7 and e["data"]["total"] == 7
        assert "agent" in e["data"]["where"]
    finally:
        ws.close()


def test_a_silent_autopilot_is_a_critical_alert_then_restored(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav1")
    try:
        ws.send(proto.encode(proto.Health(t=1.0, autopilot_lost=True, autopilot_losses=1)))
        ws.send(proto.encode(proto.Health(t=1.5, autopilot_lost=True, autopilot_losses=1)))  # a repeat: nothing new
        ws.send(proto.encode(proto.Health(t=2.0, autopilot_lost=False, autopilot_losses=1)))
        (lost,) = _alerts(api, "autopilot_lost", "uav1")
        assert lost["severity"] == "critical" and lost["data"]["total"] == 1
        (back,) = _alerts(api, "autopilot_restored", "uav1")
        assert back["severity"] == "info" and back["seq"] > lost["seq"]
    finally:
        ws.close()


def test_an_autopilot_leaving_offboard_is_one_warning_per_loss(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav2")
    try:
        ws.send(proto.encode(proto.Health(t=1.0, offboard_losses=1)))
        ws.send(proto.encode(proto.Health(t=1.5, offboard_losses=1)))  # a repeat: nothing new
        ws.send(proto.encode(proto.Health(t=2.0, offboard_losses=3)))
        first, second = _alerts(api, "offboard_lost", "uav2", count=2)
        assert first["severity"] == "warning" and first["data"]["new"] == 1 and first["data"]["total"] == 1
        assert second["data"]["new"] == 2 and second["data"]["total"] == 3
    finally:
        ws.close()


def test_link_up_but_silent_is_an_alert(fast) -> None:
    api = Api(fast)
    ws = _link(fast, "uav1")
    try:
        before = len(_alerts(api, "link_silent", "uav1", timeout=0))
        (silent,) = _alerts(api, "link_silent", "uav1", count=before + 1)[before:]
        assert silent["severity"] == "warning" and silent["data"]["silent_s"] >= 0.8
        status = {u["id"]: u for u in api.get("/api/uavs").json()}["uav1"]
        assert status["connected"], "a silent link is still up: the alert is the only sign"
        _telemetry(ws, (1.0, 1.0, 1.0))
        active = _alerts(api, "link_active", "uav1")
        assert active and active[-1]["severity"] == "info"
    finally:
        ws.close()
