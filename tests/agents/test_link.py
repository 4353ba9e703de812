"""The GCS link client against a real websocket server speaking coopsar.protocol on loopback."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from agents.link import GcsLink, LinkConfig, default_seq_start
from coopsar.protocol import (
    MAX_SCAN_SEQ,
    Hold,
    Land,
    LinkReport,
    ProtocolError,
    Reached,
    Resume,
    TaskRequest,
    Telemetry,
    Welcome,
)
from tests.agents.ws_server import ScriptedServer

pytestmark = pytest.mark.integration


def until(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


@pytest.fixture
def server() -> Iterator[ScriptedServer]:
    s = ScriptedServer()
    yield s
    s.close()


def link_for(url: str, **kw: object) -> GcsLink:
    return GcsLink(LinkConfig(url=url, uav_id="uav1", token="secret", backoff_max_s=0.5, **kw)).start()


def test_hello_welcome_and_messages_in_order(server: ScriptedServer) -> None:
    link = link_for(server.url)
    try:
        assert link.wait_connected(5)
        assert isinstance(link.poll()[0], Welcome)
        link.send(TaskRequest(request_id=1))
        link.send(Reached(assignment_id=3, node="T1"))
        link.send_telemetry(Telemetry(t=1.0, position=(1.0, 2.0, 3.0)))
        assert until(lambda: len(server.messages) >= 3)
        kinds = [m.type for m in server.messages]
        assert kinds[:2] == ["task_request", "reached"] and "telemetry" in kinds
        server.push(Hold(reason="conflict"), Resume(), Land(reason="sync", issued_at=1.0))
        got: list = []
        assert until(lambda: got.extend(link.poll()) or len(got) >= 3)
        assert [m.type for m in got] == ["hold", "resume", "land"]
    finally:
        link.close()


def test_reconnects_with_backoff_when_server_comes_up_late() -> None:
    with socket.socket() as s:  # reserve a free port, then release it for the late server
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = link_for(f"ws://127.0.0.1:{port}/ws/uav")
    try:
        time.sleep(1.0)
        assert not link.connected
        link.send(TaskRequest(request_id=7))  # queued while offline
        server = ScriptedServer(port=port)
        try:
            assert link.wait_connected(5)
            assert until(lambda: any(isinstance(m, TaskRequest) and m.request_id == 7 for m in server.messages))
        finally:
            server.close()
    finally:
        link.close()


def test_scans_survive_a_dropped_link_until_acknowledged(server: ScriptedServer) -> None:
    link = link_for(server.url, scan_resend_s=0.5, seq_start=100)
    try:
        assert link.wait_connected(5)
        server.ack_filter = lambda seq: seq % 2 == 0  # acks for odd scans get "lost"
        pts = np.zeros((50, 3), np.float32)
        seqs = [link.send_scan(pts, (0.0, 0.0, 1.0, 0.0), stamp=i * 0.1) for i in range(10)]
        assert seqs == list(range(100, 110))
        assert until(lambda: set(server.scan_seqs) == set(seqs))
        assert link.pending_scans == 5
        server.drop_all()
        more = [link.send_scan(pts, (0.0, 0.0, 1.0, 0.0), stamp=2.0 + i) for i in range(5)]  # sent while down
        server.ack_filter = lambda seq: True
        assert until(lambda: link.pending_scans == 0)
        assert server.acked == set(seqs) | set(more)
        assert link.stats.connects >= 2 and link.stats.scans_acked == 15
    finally:
        link.close()


def test_telemetry_is_latest_only(server: ScriptedServer) -> None:
    link = link_for(server.url)
    try:
        for i in range(200):
            link.send_telemetry(Telemetry(t=float(i), position=(0.0, 0.0, 0.0)))
        assert link.wait_connected(5)
        assert until(lambda: any(getattr(m, "t", None) == 199.0 for m in server.messages))
        assert sum(m.type == "telemetry" for m in server.messages) < 200
    finally:
        link.close()


def test_wrong_token_is_refused_without_retry_storm(server: ScriptedServer) -> None:
    link = GcsLink(LinkConfig(url=server.url, uav_id="uav1", token="wrong", backoff_max_s=0.2)).start()
    try:
        assert until(lambda: link.refused is not None, 5)
        assert "bad_token" in str(link.refused)
        hellos = server.hellos
        time.sleep(0.6)
        assert server.hellos == hellos and not link.connected
    finally:
        link.close()


def test_silence_tracks_the_server(server: ScriptedServer) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    unheard = link_for(f"ws://127.0.0.1:{port}/ws/uav")  # nobody listens: it never hears anything
    try:
        assert not unheard.wait_connected(0.5)
        assert unheard.silence_s() == float("inf")
    finally:
        unheard.close()
    link = link_for(server.url)  # (its first message can arrive before any check here, under load)
    try:
        assert link.wait_connected(5)
        assert link.silence_s() < 1.0
        server.close()
        assert until(lambda: not link.connected, 5)
    finally:
        link.close()


def test_seq_never_wraps() -> None:
    """At the last sequence number the link refuses to number another scan instead of wrapping to 0."""
    link = GcsLink(LinkConfig(url="ws://127.0.0.1:9/ws/uav", uav_id="uav1", seq_start=MAX_SCAN_SEQ))
    pts = np.zeros((5, 3), np.float32)
    assert link.send_scan(pts, (0.0, 0.0, 1.0, 0.0), 0.0) == MAX_SCAN_SEQ
    with pytest.raises(ProtocolError) as exc:
        link.send_scan(pts, (0.0, 0.0, 1.0, 0.0), 0.0)
    assert exc.value.code == "seq_exhausted" and link.pending_scans == 1
    assert default_seq_start() > 2**50  # microseconds since 1970: far past the old 32-bit range


def test_outbox_overflow_is_counted_and_reported() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = link_for(f"ws://127.0.0.1:{port}/ws/uav", max_outbox=5)
    try:
        for i in range(8):  # offline: only the newest 5 are kept
            link.send(TaskRequest(request_id=i))
        assert link.stats.messages_dropped == 3 and link.queued_messages == 5
        late = ScriptedServer(port=port)
        try:
            assert until(lambda: any(isinstance(m, LinkReport) for m in late.messages))
            (report,) = [m for m in late.messages if isinstance(m, LinkReport)]
            assert report.messages_dropped == 3 and report.scans_dropped == 0
            assert [m.request_id for m in late.messages if isinstance(m, TaskRequest)] == [3, 4, 5, 6, 7]
        finally:
            late.close()
    finally:
        link.close()
