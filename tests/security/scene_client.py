"""A minimal viser client for the security tests: speaks viser's websocket protocol."""

from __future__ import annotations

import contextlib

import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from web.bench_dashboards import camera_message

SUBPROTOCOL = f"viser-v{viser.__version__}"


def open_viser(url: str, headers: dict[str, str] | None = None) -> ClientConnection:
    """Open a viser websocket at ``url`` and speak first (a camera message)."""
    ws = connect(url, subprotocols=[SUBPROTOCOL], additional_headers=headers or {}, max_size=None, open_timeout=10)  # type: ignore[list-item]
    with contextlib.suppress(ConnectionClosed):  # a refused connection may be closed already
        ws.send(camera_message())
    return ws


def drain(ws: ClientConnection, quiet_s: float = 2.0) -> tuple[int, int | None]:
    """Read until the server closes or stays quiet for ``quiet_s``: (messages read, close code or None)."""
    n = 0
    try:
        while True:
            ws.recv(timeout=quiet_s)
            n += 1
    except ConnectionClosed as exc:
        return n, exc.rcvd.code if exc.rcvd is not None else None
    except TimeoutError:
        return n, None
