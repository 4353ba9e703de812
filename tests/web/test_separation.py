"""The separation guard on a real server: a UAV flying into another is held, then resumed, over real links."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coopsar import protocol as proto
from tests.web.conftest import Api, make_settings
from tests.web.uav_ws import next_message, uav_link
from web.server import BackgroundServer

pytestmark = pytest.mark.integration


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[BackgroundServer]:
    with BackgroundServer(make_settings(tmp_path, separation_guard="on")) as s:
        yield s


def _fly(ws, t: float, p, v=(0.0, 0.0, 0.0)) -> None:
    ws.send(proto.encode(proto.Telemetry(t=t, position=p, velocity=v, landed=False, armed=True, mode="OFFBOARD")))


def _events(api: Api, kind: str) -> list[dict]:
    return api.get("/api/events", params={"kind": kind}).json()


def _wait(check, timeout: float = 8.0):
    end = time.time() + timeout
    while time.time() < end:
        if value := check():
            return value
        time.sleep(0.05)
    raise AssertionError("timed out")


def _first_leg(api: Api, w1, w2) -> tuple[proto.Assignment, tuple[float, float, float], float, float]:
    """Start a mapping mission; uav1's assignment, where its first leg starts, and the leg's direction."""
    mid = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
    assert api.post(f"/api/missions/{mid}/start").status_code == 200
    a1 = next_message(w1, proto.Assignment)
    next_message(w2, proto.Assignment)
    start, ahead = a1.path[0].position, a1.path[1].position
    d = math.dist(start[:2], ahead[:2])
    return a1, start, (ahead[0] - start[0]) / d, (ahead[1] - start[1]) / d


def test_a_uav_flying_into_another_is_held_and_resumed_once_clear(srv: BackgroundServer) -> None:
    api = Api(srv)
    w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
    try:
        a1, start, ux, uy = _first_leg(api, w1, w2)
        z = 1.0
        p1 = (start[0], start[1], z)
        # uav2 hovers 1.6 m ahead on uav1's first leg; uav1 flies at it at 0.8 m/s
        p2 = (start[0] + 1.6 * ux, start[1] + 1.6 * uy, z)
        _fly(w2, 1.0, p2)
        _fly(w1, 1.0, p1, (0.8 * ux, 0.8 * uy, 0.0))
        hold = next_message(w1, proto.Hold)
        assert hold.reason == "separation: uav2 ahead" and hold.assignment_id == a1.assignment_id
        (ev,) = _wait(lambda: _events(api, "separation_hold"))
        assert ev["uav_id"] == "uav1" and ev["data"]["other"] == "uav2" and ev["severity"] == "info"
        assert ev["data"]["predicted_m"] < ev["data"]["limit_m"] == pytest.approx(1.25)
        assert api.get("/api/uavs").json()[0]["held"] is False  # the guard's hold is not the operator's
        # uav1 stops; uav2 stays: no resume while going on would meet it again
        _fly(w1, 1.2, p1)
        time.sleep(1.5)
        _fly(w1, 1.4, p1)
        assert _events(api, "separation_resume") == []
        # uav2 leaves sideways, far: uav1 goes on
        _fly(w2, 2.0, (p2[0] - 3.0 * uy, p2[1] + 3.0 * ux, z))
        _fly(w1, 2.0, p1)
        resume = next_message(w1, proto.Resume)
        assert resume.assignment_id == a1.assignment_id
        (ev,) = _wait(lambda: _events(api, "separation_resume"))
        assert ev["uav_id"] == "uav1" and ev["data"]["held_s"] >= 1.0
        assert _events(api, "separation_standoff") == [] and _events(api, "uav_collision") == []
    finally:
        w1.close()
        w2.close()


def test_the_guard_never_holds_or_resumes_a_uav_the_operator_holds(srv: BackgroundServer) -> None:
    api = Api(srv)
    w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
    try:
        mid = api.post("/api/missions", {"mission": "mapping", "allocator": "greedy"}).json()["id"]
        assert api.post(f"/api/missions/{mid}/start").status_code == 200
        a1 = next_message(w1, proto.Assignment)
        next_message(w2, proto.Assignment)
        assert api.post("/api/uavs/uav1/command", {"command": "hold"}).status_code == 200
        next_message(w1, proto.Hold)
        start = a1.path[0].position
        # the operator's uav1 drifts at uav2, then uav2 leaves: the guard stays off uav1
        _fly(w2, 1.0, (start[0] + 1.6, start[1], 1.0))
        _fly(w1, 1.0, (start[0], start[1], 1.0), (0.8, 0.0, 0.0))
        time.sleep(1.2)
        _fly(w2, 2.0, (start[0] + 1.6, start[1] + 5.0, 1.0))
        _fly(w1, 2.0, (start[0], start[1], 1.0))
        with pytest.raises(TimeoutError):
            next_message(w1, proto.Resume, timeout=1.5)
        assert "uav1" not in [e["uav_id"] for e in _events(api, "separation_hold")]
        assert next(u for u in api.get("/api/uavs").json() if u["id"] == "uav1")["held"] is True
    finally:
        w1.close()
        w2.close()


def test_by_default_a_two_uav_fleet_is_not_guarded(tmp_path: Path) -> None:
    """``separation_guard="auto"``: the guard acts on fleets of three or more (sapience has two)."""
    with BackgroundServer(make_settings(tmp_path)) as srv:
        api = Api(srv)
        w1, w2 = uav_link(srv, "uav1"), uav_link(srv, "uav2")
        try:
            _a1, start, ux, uy = _first_leg(api, w1, w2)
            _fly(w2, 1.0, (start[0] + 1.6 * ux, start[1] + 1.6 * uy, 1.0))
            _fly(w1, 1.0, (start[0], start[1], 1.0), (0.8 * ux, 0.8 * uy, 0.0))
            with pytest.raises(TimeoutError):
                next_message(w1, proto.Hold, timeout=1.5)
            assert _events(api, "separation_hold") == []
        finally:
            w1.close()
            w2.close()
