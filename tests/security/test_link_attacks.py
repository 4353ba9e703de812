"""Drone-link attacks: deep nesting, coerced values, absurd coordinates, non-ASCII tokens,
and a UAV that never reads (its link is closed with a reason; the server's memory stays bounded)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import ClientConnection, connect

from coopsar import protocol as proto
from tests.security.helpers import RawWebSocket, rss_mb, settled_rss_mb, wait_for
from tests.web.server_proc import OPERATOR, UAV_TOKENS, ServerProcess, write_config
from web.server import BackgroundServer

pytestmark = pytest.mark.integration


def _hello(uav: str = "uav1", token: str | None = None) -> str:
    token = UAV_TOKENS[uav] if token is None else token
    return json.dumps({"type": "hello", "uav_id": uav, "token": token, "version": proto.PROTOCOL_VERSION})


@pytest.fixture(scope="module")
def link(server: BackgroundServer) -> Iterator[ClientConnection]:
    ws = connect(f"{server.ws_url}/ws/uav", max_size=None, open_timeout=5)
    ws.send(_hello())
    assert isinstance(proto.parse_server_message(ws.recv(timeout=5)), proto.Welcome)
    yield ws
    ws.close()


def _reply(ws: ClientConnection, frame: str) -> proto.Error:
    ws.send(frame)
    msg = proto.parse_server_message(ws.recv(timeout=10))
    assert isinstance(msg, proto.Error), msg
    return msg


def _alive(ws: ClientConnection) -> None:
    ws.send(proto.encode(proto.TaskRequest(request_id=77)))
    reply = proto.parse_server_message(ws.recv(timeout=10))
    assert isinstance(reply, proto.Idle) and reply.request_id == 77


def test_deep_nesting_gets_an_error_and_the_link_stays_up(link: ClientConnection) -> None:
    """Old code: json.loads recursed 30,000 deep and the RecursionError closed the link."""
    for frame in ("[" * 30_000 + "]" * 30_000, '{"type": "telemetry", "x": ' + "[" * 20_000 + "]" * 20_000 + "}"):
        err = _reply(link, frame)
        assert err.code == "too_deep" and not err.fatal and str(proto.MAX_JSON_DEPTH) in err.message
    _alive(link)


@pytest.mark.parametrize(
    ("field", "value"),
    [("armed", "yes"), ("position", [0, 0, False]), ("t", "12"), ("landed", 1), ("battery", "0.5")],
)
def test_coerced_values_are_refused(link: ClientConnection, field: str, value: object) -> None:
    """Old code: pydantic's lax mode turned "yes" into True and false into 0.0, silently."""
    msg = {"type": "telemetry", "t": 1.0, "position": [1.0, 1.0, 1.0], field: value}
    err = _reply(link, json.dumps(msg))
    assert err.code == "invalid_message" and field in err.message
    _alive(link)


@pytest.mark.parametrize("position", [[1e308, 0, 1], [0, -1e308, 1], [0, 0, 5000.0], [-3000.0, 1.0, 1.0]])
def test_absurd_coordinates_are_refused(link: ClientConnection, position: list[float]) -> None:
    """Old code: any finite float was a position (1e308 included)."""
    err = _reply(link, json.dumps({"type": "telemetry", "t": 1.0, "position": position}))
    assert err.code == "invalid_message" and "position" in err.message
    _alive(link)


def test_positions_inside_the_arena_margin_are_accepted(link: ClientConnection, server: BackgroundServer) -> None:
    arena = server.app.state.runtime.scenario.arena
    edge = [arena.max[0] + 900.0, arena.min[1], arena.min[2]]  # drifted, not corrupt: kept (the watchdog alerts)
    link.send(json.dumps({"type": "telemetry", "t": 2.0, "position": edge}))
    _alive(link)  # no error came before the idle reply
    assert server.app.state.runtime.live["uav1"].telemetry.position == pytest.approx(tuple(edge))


def test_non_ascii_link_token_is_a_bad_token_not_a_crash(server: BackgroundServer) -> None:
    """Old code: secrets.compare_digest raised TypeError on a non-ASCII str and the link died unanswered."""
    with connect(f"{server.ws_url}/ws/uav", open_timeout=5) as ws:
        ws.send(_hello("uav2", token="jeton-ünïcødé-☃"))
        err = proto.parse_server_message(ws.recv(timeout=5))
        assert isinstance(err, proto.Error) and err.code == "bad_token" and err.fatal


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BackgroundServer]:
    from tests.web.conftest import make_settings

    with BackgroundServer(make_settings(tmp_path_factory.mktemp("sec-link"))) as srv:
        yield srv


def test_a_uav_that_never_reads_is_closed_and_memory_stays_bounded(tmp_path: Path) -> None:
    """Old code: replies to a UAV that never reads queued without bound (~124 MB RSS), the link never closed."""
    srv = ServerProcess(write_config(tmp_path / "cfg.json", link_queue_max=1000, link_queue_grace_s=1.0)).start()
    try:
        assert srv.proc is not None
        before = settled_rss_mb(srv.proc.pid)
        ws = RawWebSocket("127.0.0.1", srv.port, rcvbuf=4096)
        ws.send_text(_hello())
        assert json.loads(ws.read_text())["type"] == "welcome"
        frame = json.dumps({"type": "no_such_type", "pad": "x" * 200})  # each earns an error reply
        sent = 0
        closed_by_server = False
        try:
            while sent < 400_000:
                for _ in range(500):
                    ws.send_text(frame)
                sent += 500
                if sent % 10_000 == 0 and srv.get("/api/stats").json()["links"] == 0:
                    closed_by_server = True
                    break
        except OSError:  # the server closed the socket under us
            closed_by_server = True
        ws.close()
        stats = srv.get("/api/stats").json()
        after = rss_mb(srv.proc.pid)
        print(f"never-reading UAV: sent {sent} frames, RSS {before:.1f} -> {after:.1f} MiB, stats {stats}")
        assert closed_by_server and stats["links"] == 0
        assert stats["link_frames_dropped"] > 0
        assert after - before < 50.0
        assert wait_for(lambda: any("outbound queue full" in line for line in srv.lines), 10)
    finally:
        srv.stop()


def test_health_is_still_served_after_the_attacks(server: BackgroundServer) -> None:
    r = httpx.get(f"{server.url}/api/health", headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=5)
    assert r.status_code == 200
