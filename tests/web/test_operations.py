"""The operator's REST endpoints: alerts and acknowledgement, pre-start checks, mission history
after a restart, reassigning a task, return-all, resume after hold, and map file downloads.

Each test runs the real server in a thread (``BackgroundServer``, a temporary SQLite file)
with real drone-link websockets (``tests/web/uav_ws.py``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coopsar import protocol as proto
from gcs.store import SqliteStore
from tests.web.conftest import Api, make_settings
from tests.web.uav_ws import next_message, uav_link
from web.server import BackgroundServer

pytestmark = pytest.mark.integration


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path)) as s:
        yield s


def _telemetry(ws, position, t: float = 1.0, battery: float = 0.9) -> None:
    ws.send(proto.encode(proto.Telemetry(t=t, position=position, landed=False, battery=battery)))


def _wait(check, timeout: float = 8.0, what: str = "condition"):
    end = time.time() + timeout
    while time.time() < end:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_start_is_refused_without_uavs_and_with_an_implausible_estimate(srv: BackgroundServer) -> None:
    api = Api(srv)
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    pre = api.get(f"/api/missions/{mid}/preflight").json()
    assert pre["ok"] is False and pre["needs"] == 1
    assert [u["connected"] for u in pre["uavs"]] == [False, False]
    r = api.post(f"/api/missions/{mid}/start")
    assert r.status_code == 409
    assert "needs 1 connected UAV" in r.json()["detail"] and "not connected: uav1, uav2" in r.json()["detail"]
    ws = uav_link(srv, "uav1")
    try:
        _telemetry(ws, (1.0, 1.0, 55.0))  # the 55 m estimate in a 3 m building
        pre = _wait(lambda: (p := api.get(f"/api/missions/{mid}/preflight").json())["uavs"][0]["implausible"] and p)
        assert pre["ok"] is False and "outside the arena" in pre["uavs"][0]["implausible"]
        assert pre["uavs"][0]["position"] == [1.0, 1.0, 55.0] and pre["uavs"][0]["altitude_m"] == pytest.approx(55.0)
        r = api.post(f"/api/missions/{mid}/start")
        assert r.status_code == 409 and "uav1: implausible estimate" in r.json()["detail"]
        _telemetry(ws, (0.5, 0.5, 0.1), t=2.0)
        pre = _wait(lambda: (p := api.get(f"/api/missions/{mid}/preflight").json())["ok"] and p)
        assert pre["uavs"][0]["node"] is not None
        assert api.post(f"/api/missions/{mid}/start").json()["state"] == "running"
        refused = api.get("/api/events", params={"kind": "start_refused"}).json()
        assert len(refused) == 2 and refused[0]["severity"] == "warning"
    finally:
        ws.close()


def test_an_alert_is_listed_colours_its_uav_and_its_ack_is_persisted(srv: BackgroundServer) -> None:
    api = Api(srv)
    ws = uav_link(srv, "uav2")
    try:
        _telemetry(ws, (1.0, 1.0, 1.0))
        _telemetry(ws, (1.0, 1.0, 30.0), t=2.0)
        alert = _wait(lambda: next((a for a in api.get("/api/alerts?open=true").json() if a["uav_id"] == "uav2"), None))
        assert alert["kind"] == "pose_out_of_arena" and alert["severity"] == "critical" and alert["open"]
        levels = api.get("/api/alerts/uavs").json()
        assert levels["uav2"]["level"] == "critical" and "implausible position estimate" in levels["uav2"]["reasons"]
        assert levels["uav1"]["reasons"] == ["no drone link"]
        card = next(u for u in api.get("/api/uavs").json() if u["id"] == "uav2")
        assert card["alert"]["level"] == "critical"
        not_alert = api.get("/api/events", params={"kind": "link_up"}).json()[0]["seq"]
        r = api.post(f"/api/alerts/{not_alert}/ack", {"note": "x"})
        assert r.status_code == 404 and "only warning and critical events are alerts" in r.json()["detail"]
        assert (
            api.post(
                f"/api/alerts/{alert['seq']}/ack", {"note": "sensor glitch"}, token="viewer-token-0123"
            ).status_code
            == 403
        )
        done = api.post(f"/api/alerts/{alert['seq']}/ack", {"note": "sensor glitch"}).json()
        assert done["open"] is False and done["acked_by"] == "operator" and done["ack_note"] == "sensor glitch"
        assert all(a["seq"] != alert["seq"] for a in api.get("/api/alerts?open=true").json())
        assert api.get("/api/alerts/uavs").json()["uav2"]["level"] == "ok"
        assert api.get("/api/events", params={"kind": "alert_acknowledged"}).json()[0]["data"]["seq"] == alert["seq"]
    finally:
        ws.close()
    store = SqliteStore(srv.settings.db)
    try:
        assert alert["seq"] in store.alert_acks()
    finally:
        store.close()


def test_history_lists_a_past_mission_with_its_report_after_a_restart(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with BackgroundServer(settings) as first:
        api = Api(first)
        ws = uav_link(first, "uav1")
        try:
            _telemetry(ws, (0.5, 0.5, 0.1))
            mid = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
            _wait(lambda: api.get(f"/api/missions/{mid}/preflight").json()["ok"])
            assert api.post(f"/api/missions/{mid}/start").status_code == 200
            a = next_message(ws, proto.Assignment)
            ws.send(proto.encode(proto.Reached(assignment_id=a.assignment_id, node=a.path[-1].node)))
            _wait(lambda: api.get(f"/api/missions/{mid}").json()["done"] == 1)
            assert api.post(f"/api/missions/{mid}/abort").json()["state"] == "aborted"
        finally:
            ws.close()
    with BackgroundServer(settings) as second:
        api = Api(second)
        assert api.get("/api/missions").json() == []  # nothing live in memory
        (past,) = api.get("/api/missions/history").json()
        assert past["id"] == mid and past["state"] == "aborted" and (past["done"], past["total"]) == (1, 13)
        assert past["report"] == f"/api/missions/{mid}/report"
        report = api.get(past["report"]).json()
        assert report["state"] == "aborted" and report["per_uav"]["uav1"]["tasks_done"] == [a.task]
        assert report["event_counts"]["mission_state"] == 2 and report["duration_s"] > 0
        assert api.get(f"/api/missions/{mid}").json()["done"] == 1
        assert api.get("/api/missions/m9999/report").status_code == 404
        assert api.get("/api/events", params={"kind": "mission_restored"}).json() == []  # reading restores nothing


def test_a_task_is_reassigned_through_the_checks_and_refusals_say_why(srv: BackgroundServer) -> None:
    api = Api(srv)
    w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
    try:
        _telemetry(w1, (0.5, 0.5, 0.1))
        _telemetry(w2, (0.5, 3.5, 0.1))
        mid = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
        _wait(lambda: api.get(f"/api/missions/{mid}/preflight").json()["ok"])
        api.post(f"/api/missions/{mid}/start")
        a1, a2 = next_message(w1, proto.Assignment), next_message(w2, proto.Assignment)
        r = api.post(f"/api/missions/{mid}/tasks/{a1.task}/reassign", {"uav": "uav1"})
        assert r.status_code == 409 and "already flies" in r.json()["detail"]
        r = api.post(f"/api/missions/{mid}/tasks/NOPE/reassign", {"uav": "uav2"})
        assert r.status_code == 409 and "has no task 'NOPE'" in r.json()["detail"]
        r = api.post(f"/api/missions/{mid}/tasks/{a1.task}/reassign", {"uav": "uav9"})
        assert r.status_code == 409 and "not part of mission" in r.json()["detail"]
        out = api.post(f"/api/missions/{mid}/tasks/{a1.task}/reassign", {"uav": "uav2"}).json()
        assert out["uav"] == "uav2" and out["previous"] == "uav1" and out["path"][-1] == a1.path[-1].node
        got = next_message(w2, proto.Assignment)
        assert got.task == a1.task and got.assignment_id == out["assignment_id"]
        back = next_message(w1, proto.Assignment)  # the old holder is dispatched again: another task
        assert back.task not in (a1.task,)
        tasks = {t["id"]: t for t in api.get(f"/api/missions/{mid}").json()["tasks"]}
        assert tasks[a1.task]["uav"] == "uav2" and tasks[a2.task]["status"] in ("pending", "assigned")
        kinds = [e["kind"] for e in api.get(f"/api/missions/{mid}/events").json()]
        assert "task_reassigned" in kinds and "reassign_refused" in kinds
    finally:
        w1.close()
        w2.close()


def test_return_all_needs_its_words_pauses_and_sends_every_uav_home(srv: BackgroundServer) -> None:
    api = Api(srv)
    w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
    try:
        _telemetry(w1, (0.5, 0.5, 0.1))
        _telemetry(w2, (0.5, 3.5, 0.1))
        mid = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
        _wait(lambda: api.get(f"/api/missions/{mid}/preflight").json()["ok"])
        api.post(f"/api/missions/{mid}/start")
        next_message(w1, proto.Assignment)
        r = api.post("/api/uavs/return-all", {"confirm": "yes"})
        assert r.status_code == 422 and 'confirm="RETURN ALL"' in r.json()["detail"]
        out = api.post("/api/uavs/return-all", {"confirm": "RETURN ALL"}).json()
        assert out == {"sent": ["uav1", "uav2"], "unreachable": [], "mission_paused": mid}
        assert next_message(w1, proto.ReturnHome).path[-1].node == "H1"
        assert next_message(w2, proto.ReturnHome).path
        assert api.get(f"/api/missions/{mid}").json()["state"] == "paused"
    finally:
        w1.close()
        w2.close()


def test_hold_marks_the_uav_held_until_resume(srv: BackgroundServer) -> None:
    api = Api(srv)
    ws = uav_link(srv, "uav1")
    try:
        held = lambda: next(u for u in api.get("/api/uavs").json() if u["id"] == "uav1")["held"]  # noqa: E731
        assert held() is False
        assert api.post("/api/uavs/uav1/command", {"command": "hold"}).status_code == 200
        assert isinstance(next_message(ws, proto.Hold), proto.Hold) and held() is True
        assert api.post("/api/uavs/uav1/command", {"command": "resume"}).status_code == 200
        assert isinstance(next_message(ws, proto.Resume), proto.Resume) and held() is False
    finally:
        ws.close()


def test_two_uavs_within_their_radii_are_a_collision_alert_on_both_cards(srv: BackgroundServer) -> None:
    api = Api(srv)
    w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
    try:
        _telemetry(w1, (2.0, 2.0, 1.0))
        _telemetry(w2, (4.0, 2.0, 1.0))
        time.sleep(0.3)
        assert api.get("/api/events", params={"kind": "uav_collision"}).json() == []
        _telemetry(w2, (2.5, 2.0, 1.0), t=2.0)  # 0.5 m apart, radii 0.4 + 0.4
        hits = _wait(lambda: (e := api.get("/api/events", params={"kind": "uav_collision"}).json()) and e)
        assert sorted(e["uav_id"] for e in hits) == ["uav1", "uav2"] and hits[0]["severity"] == "critical"
        assert "0.50 m apart" in hits[0]["data"]["reason"]
        levels = api.get("/api/alerts/uavs").json()
        assert levels["uav1"]["level"] == levels["uav2"]["level"] == "critical"
        _telemetry(w2, (2.6, 2.0, 1.0), t=3.0)  # still close: no second alert
        _telemetry(w2, (4.0, 2.0, 1.0), t=4.0)
        _wait(lambda: api.get("/api/events", params={"kind": "uav_separated"}).json())
        assert len(api.get("/api/events", params={"kind": "uav_collision"}).json()) == 2
    finally:
        w1.close()
        w2.close()


def test_a_rejected_mavlink_frame_is_the_alert_of_the_uav_of_its_system_id(srv: BackgroundServer) -> None:
    from gcs.mission.records import Event
    from web.alerts import uav_of

    rt = srv.app.state.runtime
    assert uav_of(rt, Event(0.0, "mavlink_rejected", None, None, {"sysid": 2, "reason": "bad signature"})) == "uav2"
    assert uav_of(rt, Event(0.0, "mavlink_rejected", None, None, {"sysid": 9})) is None
    assert uav_of(rt, Event(0.0, "no_progress", "m1", "uav1", {})) == "uav1"


def test_alerts_and_their_acks_come_back_after_a_restart(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with BackgroundServer(settings) as first:
        api = Api(first)
        ws = uav_link(first, "uav1")
        try:
            _telemetry(ws, (1.0, 1.0, 40.0))
            seen = _wait(lambda: api.get("/api/alerts?open=true").json())
        finally:
            ws.close()
        (pose,) = [a for a in seen if a["kind"] == "pose_out_of_arena"]
        api.post(f"/api/alerts/{pose['seq']}/ack", {"note": "known"})
        still_open = {a["seq"] for a in api.get("/api/alerts?open=true").json()}
    with BackgroundServer(settings) as second:
        api = Api(second)
        after = {a["seq"]: a for a in api.get("/api/alerts").json()}
        assert after[pose["seq"]]["open"] is False and after[pose["seq"]]["ack_note"] == "known"
        assert still_open <= {a["seq"] for a in api.get("/api/alerts?open=true").json()}
        assert pose["seq"] not in {a["seq"] for a in api.get("/api/alerts?open=true").json()}
