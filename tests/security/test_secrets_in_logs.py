"""No secret reaches the server's log: every token and view secret is grepped for.

On ``b800256`` uvicorn logged ``WebSocket /ws/events?token=<token>`` (the dashboard put the
token in the URL) and the scene's view ids, which were reusable capabilities, in the same
way. The server here is ``coopsar serve`` at its default (info) log level, exercised the
way the dashboard uses it: REST with bearer headers, the events websocket, the scene page
and its websocket through the proxy, and a drone link.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from coopsar import protocol as proto
from tests.security.scene_client import drain, open_viser
from tests.web.server_proc import OPERATOR, UAV_TOKENS, VIEWER, ServerProcess, write_config

pytestmark = pytest.mark.integration

VIEW_COOKIE = "coopsar_view"


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    tmp: Path = tmp_path_factory.mktemp("logs")
    srv = ServerProcess(write_config(tmp / "config.json")).start()
    yield srv
    srv.stop()


def _use_like_the_dashboard(srv: ServerProcess) -> list[str]:
    """Every authenticated path the dashboard takes; returns the secrets it used."""
    used = [OPERATOR, VIEWER, *UAV_TOKENS.values()]
    for token in (OPERATOR, VIEWER):
        assert srv.get("/api/whoami", token=token).status_code == 200
        events = connect(srv.url.replace("http", "ws") + "/ws/events", open_timeout=10)
        events.send(json.dumps({"type": "auth", "token": token}))
        assert json.loads(events.recv(timeout=10))["type"] == "hello"
        events.close()
        with httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
            view = c.post("/ui/scene/views").json()
            secret = c.cookies[VIEW_COOKIE]
            used.append(secret)
            assert c.get(view["page"]).status_code == 200
        ws = open_viser(srv.url.replace("http", "ws") + view["websocket_path"], {"Cookie": f"{VIEW_COOKIE}={secret}"})
        assert drain(ws, quiet_s=1.0)[0] > 0
        ws.close()
    link = connect(srv.ws, open_timeout=10)
    link.send(proto.encode(proto.Hello(uav_id="uav1", token=UAV_TOKENS["uav1"], version=proto.PROTOCOL_VERSION)))
    assert isinstance(proto.parse_server_message(link.recv(timeout=10)), proto.Welcome)
    link.close()
    return used


def test_no_token_or_view_secret_in_the_log(served: ServerProcess) -> None:
    secrets_used = _use_like_the_dashboard(served)
    log = "\n".join(served.lines)
    assert "/ws/events" in log and "/viser/" in log, "the log should record the websocket requests"
    leaked = [s for s in secrets_used if s in log]
    assert not leaked, f"{len(leaked)} secret(s) in the server log:\n{log[-3000:]}"
