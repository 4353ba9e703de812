"""The drone link on a real server: hello refusals, bad input answered, scans acknowledged."""

from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from coopsar import protocol as proto
from tests.web.server_proc import UAV_TOKENS

pytestmark = pytest.mark.integration


def open_link(server, uav: str = "uav1", token: str | None = None, version: int = proto.PROTOCOL_VERSION):
    ws = connect(f"{server.ws_url}/ws/uav", max_size=None, open_timeout=5)
    hello = {"type": "hello", "uav_id": uav, "token": token or UAV_TOKENS.get(uav, "x"), "version": version}
    ws.send(json.dumps(hello))
    return ws, proto.parse_server_message(ws.recv(timeout=5))


def recv(ws: ClientConnection) -> proto.BaseModel:  # type: ignore[name-defined]
    return proto.parse_server_message(ws.recv(timeout=5))


def refused(ws: ClientConnection, first) -> tuple[str, str]:
    assert isinstance(first, proto.Error) and first.fatal
    with pytest.raises(ConnectionClosed) as exc:
        ws.recv(timeout=5)
    return first.code, exc.value.rcvd.reason if exc.value.rcvd else ""


@pytest.mark.parametrize(
    ("kw", "code"),
    [
        ({"token": "wrong-token"}, "bad_token"),
        ({"version": 99}, "bad_version"),
        ({"uav": "uav7"}, "unknown_uav"),
    ],
)
def test_hello_refusals_are_explained(server, kw: dict, code: str) -> None:
    ws, first = open_link(server, **kw)
    got, reason = refused(ws, first)
    assert got == code and reason.startswith(code)
    assert first.message


def test_first_message_must_be_hello(server) -> None:
    ws = connect(f"{server.ws_url}/ws/uav", open_timeout=5)
    ws.send(json.dumps({"type": "telemetry", "t": 0, "position": [0, 0, 0]}))
    code, _ = refused(ws, recv(ws))
    assert code == "not_hello"
    ws = connect(f"{server.ws_url}/ws/uav", open_timeout=5)
    ws.send(b"\x00\x01")
    assert refused(ws, recv(ws))[0] == "not_hello"


def test_duplicate_connection_refused_and_first_kept(server) -> None:
    ws1, w = open_link(server, "uav2")
    assert isinstance(w, proto.Welcome) and w.uav_id == "uav2"
    ws2, first = open_link(server, "uav2")
    assert refused(ws2, first)[0] == "duplicate_connection"
    ws1.send(proto.encode(proto.TaskRequest(request_id=5)))
    reply = recv(ws1)
    assert isinstance(reply, proto.Idle) and reply.request_id == 5
    ws1.close()


def test_bad_input_gets_errors_and_link_survives(server) -> None:
    ws, w = open_link(server)
    assert isinstance(w, proto.Welcome)
    cases = [
        ("{nope", "malformed_json"),
        (json.dumps({"type": "warp"}), "unknown_type"),
        (json.dumps({"type": "telemetry", "t": "x", "position": [0, 0, 0]}), "invalid_message"),
        (json.dumps({"type": "reached", "assignment_id": 1, "node": "T1"}), "no_mission"),
        (json.dumps({"type": "hello", "uav_id": "uav1", "token": "t", "version": 1}), "unexpected"),
        ("x" * (proto.MAX_TEXT_BYTES + 10), "oversized"),
    ]
    for text, code in cases:
        ws.send(text)
        err = recv(ws)
        assert isinstance(err, proto.Error) and err.code == code and not err.fatal, (text[:40], err)
    ws.send(b"garbage")
    err = recv(ws)
    assert isinstance(err, proto.Error) and err.code == "bad_frame"
    ws.send(proto.encode(proto.TaskRequest(request_id=1)))
    assert isinstance(recv(ws), proto.Idle)
    ws.close()


def test_scans_acknowledged_by_seq(server) -> None:
    ws, _ = open_link(server)
    pts = np.random.default_rng(0).uniform(-5, 5, (500, 3)).astype(np.float32)
    for seq in (3, 4, 3):
        ws.send(proto.encode_scan(proto.ScanFrame("uav1", seq, 1.0, (0.0, 0.0, 1.0, 0.0), pts)))
    acks = [recv(ws) for _ in range(3)]
    assert [(a.seq, a.stored, a.duplicate) for a in acks] == [(3, True, False), (4, True, False), (3, True, True)]
    other = proto.encode_scan(proto.ScanFrame("uav2", 9, 1.0, (0.0, 0.0, 1.0, 0.0), pts))
    ws.send(other)
    err = recv(ws)
    assert isinstance(err, proto.Error) and "uav2" in err.message
    big = proto.encode_scan(proto.ScanFrame("uav1", 10, 1.0, (0, 0, 1, 0), np.zeros((100_000, 3), np.float32)))
    ws.send(big + b"\x00" * (server.settings.max_scan_bytes - len(big) + 1))
    err = recv(ws)
    assert isinstance(err, proto.Error) and err.code == "oversized"
    far = proto.encode_scan(proto.ScanFrame("uav1", 11, 1.0, (1e9, 0.0, 1.0, 0.0), pts))
    ws.send(far)
    err = recv(ws)
    assert isinstance(err, proto.Error) and err.code == "bad_frame" and "m out" in err.message
    ws.send(proto.encode(proto.Telemetry(t=1.0, position=(0, 0, 1))))
    ws.send(proto.encode(proto.TaskRequest(request_id=2)))
    assert isinstance(recv(ws), proto.Idle)
    ws.close()
