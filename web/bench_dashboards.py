"""Operator dashboards for ``coopsar bench server --dashboards K``: the load operators add.

Each dashboard is what a browser tab of the operator UI keeps open: an ``/ws/events``
websocket authenticated as the dashboard does (``{"type": "auth", "token": ...}`` as the
first message, see :mod:`web.auth`) that reads every event and telemetry frame. With at
least one dashboard the benchmark also opens a scene, as the dashboard's embedded 3-D
view does: a view granted by ``POST /ui/scene/views`` (its secret comes back as a cookie)
and viser's websocket through the token-checked proxy, which registers a client by
sending a camera message first. Both are drained as fast as they come, so the server
pays the whole fan-out (event bus, JSON encoding, the scene feed) and nothing is
throttled by a slow reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from dataclasses import dataclass, field

import httpx
import websockets

VIEW_COOKIE = "coopsar_view"
"""The scene view's cookie (``web.scene.proxy.VIEW_COOKIE``)."""


@dataclass
class DashboardCounts:
    """Frames the dashboards read while measuring."""

    events_frames: list[int] = field(default_factory=list)
    scene_frames: int = 0
    errors: list[str] = field(default_factory=list)


def camera_message() -> bytes:
    """The viewer-camera message viser's browser client sends first (it registers the client)."""
    import msgspec
    from viser import _messages

    msg = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, -5.0, 5.0),
        fov=1.3,
        near=0.01,
        far=1000.0,
        image_height=600,
        image_width=800,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(msg.as_serializable_dict())


class Dashboards:
    """K events websockets and one scene, read until :meth:`close`.

    ``measuring`` gates the counts, as the UAVs' own counters are gated.
    """

    def __init__(self, k: int, base_url: str, token: str) -> None:
        if k < 0:
            raise ValueError(f"--dashboards must be 0 or more, got {k}")
        self.k = k
        self.base_url = base_url
        self.ws_url = base_url.replace("http://", "ws://", 1)
        self.token = token
        self.counts = DashboardCounts(events_frames=[0] * k)
        self.measuring = False
        self._tasks: list[asyncio.Task[None]] = []
        self._ready: list[asyncio.Event] = []

    async def open(self, timeout: float = 60.0) -> None:
        """Connect every dashboard (and the scene); returns once each has said hello.

        Raises:
            RuntimeError: a dashboard was refused or did not connect in ``timeout`` seconds.
        """
        if self.k == 0:
            return
        for i in range(self.k):
            ev = asyncio.Event()
            self._ready.append(ev)
            self._tasks.append(asyncio.create_task(self._events(i, ev)))
        ev = asyncio.Event()
        self._ready.append(ev)
        self._tasks.append(asyncio.create_task(self._scene(ev)))
        waits = [asyncio.create_task(e.wait()) for e in self._ready]
        done, pending = await asyncio.wait([*waits, *self._tasks], timeout=timeout, return_when="FIRST_EXCEPTION")
        for t in pending:
            if t in waits:
                t.cancel()
        failed = [t for t in done if t in self._tasks and t.exception() is not None]
        if failed:
            raise RuntimeError(f"dashboard failed: {failed[0].exception()!r}")
        if not all(e.is_set() for e in self._ready):
            raise RuntimeError(f"dashboards not connected within {timeout:.0f} s")

    async def _events(self, i: int, ready: asyncio.Event) -> None:
        async with websockets.connect(f"{self.ws_url}/ws/events", max_size=None, open_timeout=30) as ws:
            await ws.send(json.dumps({"type": "auth", "token": self.token}))
            hello = json.loads(await ws.recv())
            if hello.get("type") != "hello":
                raise RuntimeError(f"events websocket {i} refused: {hello}")
            ready.set()
            async for _raw in ws:
                if self.measuring:
                    self.counts.events_frames[i] += 1

    async def _scene(self, ready: asyncio.Event) -> None:
        async with httpx.AsyncClient(
            base_url=self.base_url, headers={"Authorization": f"Bearer {self.token}"}, timeout=60
        ) as c:
            r = await c.post("/ui/scene/views")
            if r.status_code != 200:
                raise RuntimeError(f"scene view refused: {r.status_code} {r.text[:200]}")
            view = r.json()
            secret = c.cookies.get(VIEW_COOKIE)
        if not secret:
            raise RuntimeError("scene view granted without its cookie")
        import viser

        async with websockets.connect(
            self.ws_url + view["websocket_path"],
            subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            additional_headers={"Cookie": f"{VIEW_COOKIE}={secret}"},
            max_size=None,
            open_timeout=60,
        ) as ws:
            await ws.send(camera_message())
            await ws.recv()
            ready.set()
            async for _raw in ws:
                if self.measuring:
                    self.counts.scene_frames += 1

    async def close(self) -> None:
        """Close every connection; a dashboard that failed while measuring is recorded in ``errors``."""
        for t in self._tasks:
            if t.done() and not t.cancelled() and t.exception() is not None:
                self.counts.errors.append(repr(t.exception()))
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
