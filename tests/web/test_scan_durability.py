"""Scans on a real server: acknowledged only when on disk, de-duplicated across a SIGKILL and
restart, 64-bit sequence numbers, refusals that name the scan, and the agent link's handling
of refusals and of a buffer that overflowed during an outage."""

from __future__ import annotations

import json
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from agents.link import GcsLink, LinkConfig
from coopsar import protocol as proto
from tests.web.server_proc import UAV_TOKENS, ServerProcess, write_config

pytestmark = pytest.mark.integration

POSE = (0.0, 0.0, 1.0, 0.0)


def until(cond: Callable[[], bool], timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def scan(seq: int, seed: int | None = None, pose: tuple = POSE, n: int = 300) -> bytes:
    pts = np.random.default_rng(seq if seed is None else seed).uniform(-5, 5, (n, 3)).astype(np.float32)
    return proto.encode_scan(proto.ScanFrame("uav1", seq, 1.0, pose, pts))


def link(srv: ServerProcess) -> ClientConnection:
    ws = connect(srv.ws, max_size=None, open_timeout=10)
    ws.send(proto.encode(proto.Hello(uav_id="uav1", token=UAV_TOKENS["uav1"], version=proto.PROTOCOL_VERSION)))
    assert isinstance(proto.parse_server_message(ws.recv(timeout=10)), proto.Welcome)
    return ws


def reply(ws: ClientConnection) -> proto.BaseModel:  # type: ignore[name-defined]
    return proto.parse_server_message(ws.recv(timeout=10))


def points(srv: ServerProcess, mission: str = "unassigned") -> int:
    r = srv.get(f"/api/maps/{mission}")
    return r.json()["points"] if r.status_code == 200 else 0


def events(srv: ServerProcess, kind: str) -> list[dict]:
    return srv.get("/api/events", params={"kind": kind, "limit": 10000}).json()


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[ServerProcess]:
    s = ServerProcess(write_config(tmp_path / "settings.json", link_timeout_s=None)).start()
    yield s
    s.kill()


def test_dedup_and_map_survive_sigkill_restart(srv: ServerProcess) -> None:
    ws = link(srv)
    seqs = [1, 2, 3, 2**32 - 1, 2**32, 2**32 + 1]  # across the old 32-bit limit
    for seq in seqs:
        ws.send(scan(seq))
        ack = reply(ws)
        assert isinstance(ack, proto.ScanAck) and (ack.seq, ack.stored, ack.duplicate) == (seq, True, False)
    before = points(srv)
    assert before > 1000
    srv.kill()  # SIGKILL right after the acks: no shutdown handler runs
    srv.start()
    assert points(srv) == before, "the live clouds are rebuilt from disk"
    restored = events(srv, "scans_restored")
    assert restored and restored[-1]["data"]["scans"] == len(seqs)
    ws = link(srv)
    for seq in (2, 2**32):  # old numbers sent again after the restart
        ws.send(scan(seq))
        ack = reply(ws)
        assert isinstance(ack, proto.ScanAck) and (ack.seq, ack.stored, ack.duplicate) == (seq, True, True)
    assert points(srv) == before, "a duplicate is acknowledged, not stored twice"
    uav = srv.get("/api/maps/unassigned").json()["uavs"]["uav1"]
    assert (uav["stored"], uav["scans"]) == (len(seqs), len(seqs)), "stored: the scan log's count, after the restart"
    ws.send(scan(proto.MAX_SCAN_SEQ))  # the last valid number
    ack = reply(ws)
    assert isinstance(ack, proto.ScanAck) and ack.stored and not ack.duplicate
    assert points(srv) > before
    stats = srv.get("/api/stats").json()
    assert (stats["scans"], stats["scans_duplicate"]) == (3, 2)
    ws.close()


def test_refused_scans_get_an_error_naming_them_never_an_ack(srv: ServerProcess) -> None:
    ws = link(srv)
    past = scan(9)
    past = past[:8] + struct.pack("<Q", proto.MAX_SCAN_SEQ + 1) + past[16:]  # only a hand-made frame gets here
    nan = scan(12)[:-4] + struct.pack("<f", float("nan"))
    cases = [
        (past, proto.MAX_SCAN_SEQ + 1, "bad_frame", "never wraps"),
        (scan(10, pose=(1e9, 0.0, 1.0, 0.0)), 10, "bad_frame", "m out"),
        (
            proto.encode_scan(proto.ScanFrame("uav2", 11, 1.0, POSE, np.zeros((3, 3), np.float32))),
            11,
            "bad_frame",
            "uav2",
        ),
        (nan, 12, "bad_frame", "NaN"),
    ]
    for data, seq, code, words in cases:
        ws.send(data)
        err = reply(ws)
        assert isinstance(err, proto.Error), err
        assert (err.code, err.seq, err.ref, err.fatal) == (code, seq, "scan", False) and words in err.message
    ws.send(scan(20))
    assert isinstance(reply(ws), proto.ScanAck)
    ws.send(scan(20, seed=4242))  # a different scan under a used number
    err = reply(ws)
    assert isinstance(err, proto.Error) and (err.code, err.seq) == ("seq_conflict", 20)
    ws.send(proto.encode(proto.TaskRequest(request_id=1)))
    assert isinstance(reply(ws), proto.Idle), "nothing else (no late ack) was queued for the refused scans"
    refused = events(srv, "scan_refused")
    assert [e["data"]["seq"] for e in refused] == [proto.MAX_SCAN_SEQ + 1, 10, 11, 12, 20]
    assert all(e["severity"] == "warning" and e["uav_id"] == "uav1" for e in refused)
    assert srv.get("/api/stats").json()["scans_refused"] == 5
    ws.close()


def agent(url: str, **kw: object) -> GcsLink:
    cfg = LinkConfig(url=url, uav_id="uav1", token=UAV_TOKENS["uav1"], backoff_max_s=0.5, scan_resend_s=0.5, **kw)
    return GcsLink(cfg).start()


def test_agent_drops_a_refused_scan_and_counts_it(srv: ServerProcess) -> None:
    a = agent(srv.ws)
    try:
        assert a.wait_connected(10)
        pts = np.random.default_rng(0).uniform(-5, 5, (100, 3))
        good = a.send_scan(pts, POSE, 1.0)
        bad = a.send_scan(pts, (1e9, 0.0, 1.0, 0.0), 2.0)  # refused by the server: pose out of bounds
        assert until(lambda: a.pending_scans == 0 and a.stats.scans_refused == 1)
        assert a.stats.scans_acked == 1 and good < bad
        time.sleep(2.0)  # four resend periods: a refused scan is not sent again
        assert srv.get("/api/stats").json()["scans_refused"] == 1
        assert any(f"scan {bad}" in e for e in a.stats.errors)
    finally:
        a.close()


def test_agent_outage_overflow_is_reported_and_buffer_flushed(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port for a server that comes up later
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    frame_bytes = len(scan(0))
    a = agent(f"ws://127.0.0.1:{port}/ws/uav", max_buffer_bytes=10 * frame_bytes + 100)
    srv = ServerProcess(write_config(tmp_path / "settings.json", link_timeout_s=None), port=port)
    try:
        pts = np.random.default_rng(1).uniform(-5, 5, (300, 3))
        seqs = [a.send_scan(pts + i, POSE, float(i)) for i in range(25)]  # the server is down
        assert a.stats.scans_dropped == 15 and a.pending_scans == 10
        assert a.stats.dropped_seqs == (seqs[0], seqs[14])
        srv.start()
        assert a.wait_connected(20)
        assert until(lambda: a.pending_scans == 0), "the buffer is flushed after the reconnect"
        assert a.stats.scans_acked == 10
        assert until(lambda: bool(events(srv, "scan_buffer_overflow")))
        (ev,) = events(srv, "scan_buffer_overflow")
        assert ev["uav_id"] == "uav1" and ev["severity"] == "warning"
        assert ev["data"]["new"] == ev["data"]["total"] == 15 and ev["data"]["dropped_seqs"] == [seqs[0], seqs[14]]
        a.send_scan(pts, POSE, 99.0)
        assert until(lambda: a.pending_scans == 0)
        assert len(events(srv, "scan_buffer_overflow")) == 1, "reported once, not on every message"
        assert srv.get("/api/stats").json()["scans"] == 11
    finally:
        a.close()
        srv.kill()


def test_old_protocol_version_refused(srv: ServerProcess) -> None:
    """An agent of an older version (here 2: no ``abandoned``) is refused with the versions named."""
    ws = connect(srv.ws, open_timeout=10)
    old = proto.PROTOCOL_VERSION - 1
    ws.send(json.dumps({"type": "hello", "uav_id": "uav1", "token": UAV_TOKENS["uav1"], "version": old}))
    err = reply(ws)
    assert isinstance(err, proto.Error) and err.code == "bad_version"
    assert f"protocol version {old} is not supported" in err.message
    assert f"speaks {proto.PROTOCOL_VERSION}" in err.message
