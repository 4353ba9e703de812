"""A bare drone link for the server tests: hello with the test token, then typed messages."""

from __future__ import annotations

import json
import time

from websockets.sync.client import ClientConnection, connect

from coopsar import protocol as proto
from tests.web.server_proc import UAV_TOKENS


def uav_link(server, uav: str) -> ClientConnection:
    """Connect as ``uav`` and return the socket once the server said welcome."""
    ws = connect(f"{server.ws_url}/ws/uav", open_timeout=5)
    ws.send(json.dumps({"type": "hello", "uav_id": uav, "token": UAV_TOKENS[uav], "version": proto.PROTOCOL_VERSION}))
    assert proto.parse_server_message(ws.recv(timeout=5)).type == "welcome"
    return ws


def next_message(ws: ClientConnection, kind: type, timeout: float = 10.0):
    """The next server message of type ``kind`` (others are skipped)."""
    end = time.time() + timeout
    while time.time() < end:
        msg = proto.parse_server_message(ws.recv(timeout=timeout))
        if isinstance(msg, kind):
            return msg
    raise AssertionError(f"no {kind.__name__}")
