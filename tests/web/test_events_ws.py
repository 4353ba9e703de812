"""The dashboard's live events websocket: auth, history, live events and telemetry frames."""

from __future__ import annotations

import json

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.web.conftest import Api
from tests.web.server_proc import UAV_TOKENS, VIEWER

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(
    "first",
    [json.dumps({"type": "auth", "token": "wrong"}), json.dumps({"type": "subscribe"}), "not json", b"\x00\x01"],
)
def test_events_need_a_token(server, first: str | bytes) -> None:
    ws = connect(f"{server.ws_url}/ws/events", open_timeout=5)
    ws.send(first)
    reply = json.loads(ws.recv(timeout=5))
    assert reply["type"] == "error" and reply["code"] == "unauthorised"
    with pytest.raises(ConnectionClosed):
        ws.recv(timeout=5)


def test_a_token_in_the_url_is_refused(server) -> None:
    """URLs are logged; the server refuses a token there even when it is valid."""
    ws = connect(f"{server.ws_url}/ws/events?token={VIEWER}", open_timeout=5)
    reply = json.loads(ws.recv(timeout=5))
    assert reply["type"] == "error" and "URL" in reply["message"]


def test_a_bearer_header_still_authenticates(server) -> None:
    ws = connect(f"{server.ws_url}/ws/events", additional_headers={"Authorization": f"Bearer {VIEWER}"}, open_timeout=5)
    assert json.loads(ws.recv(timeout=5)) == {"type": "hello", "role": "viewer"}
    ws.close()


def test_live_events_and_telemetry(server, api: Api) -> None:
    ws = connect(f"{server.ws_url}/ws/events", open_timeout=5)
    ws.send(json.dumps({"type": "auth", "token": VIEWER}))
    assert json.loads(ws.recv(timeout=5)) == {"type": "hello", "role": "viewer"}
    mid = api.post("/api/missions", {"mission": "mapping"}).json()["id"]
    link = connect(f"{server.ws_url}/ws/uav", open_timeout=5)
    link.send(
        json.dumps({"type": "hello", "uav_id": "uav1", "token": UAV_TOKENS["uav1"], "version": proto.PROTOCOL_VERSION})
    )
    link.recv(timeout=5)
    link.send(proto.encode(proto.Telemetry(t=1.0, position=(1.0, 2.0, 1.0), battery=0.8, landed=False)))
    seen_created = seen_link = False
    telemetry = None
    for _ in range(400):
        msg = json.loads(ws.recv(timeout=5))
        if msg["type"] == "event":
            e = msg["event"]
            seen_created |= e["kind"] == "mission_created" and e["mission_id"] == mid
            seen_link |= e["kind"] == "link_up" and e["uav_id"] == "uav1"
        elif msg["type"] == "telemetry":
            u = {x["id"]: x for x in msg["uavs"]}["uav1"]
            if u["position"] == [1.0, 2.0, 1.0]:
                telemetry = u
        if seen_created and seen_link and telemetry:
            break
    assert seen_created and seen_link and telemetry is not None
    assert telemetry["battery"] == 0.8 and telemetry["connected"] is True
    link.close()
    ws.close()
