"""Token-checked reverse proxy of the loopback viser server through the FastAPI app.

viser has no authentication of its own, so it binds to 127.0.0.1 only and browsers reach
it through these routes:

* ``POST /ui/scene/views`` (``Authorization: Bearer <token>``) checks the token with the
  server's auth and returns a short-lived, unguessable view id bound to the token's role;
* ``GET /viser/?view=<id>`` serves viser's client page (only for a live view id);
* ``WS /viser/ws/<id>`` relays the viser websocket, after telling the scene server the
  role of the connection it is about to open (viewers get no editing controls);
* ``POST /ui/scene/views/<id>/inspect`` opens a completed mission's map in that tab.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import Response
from pydantic import BaseModel
from websockets.asyncio.client import ClientConnection

from web.scene.server import SceneServer

log = logging.getLogger(__name__)

Authorise = Callable[[str], str | None]
"""Maps a bearer token to its role (``operator`` or ``viewer``), or None when invalid."""

VIEW_TTL_S = 12 * 3600.0
_MAX_FRAME = 256 * 1024 * 1024


@dataclass
class View:
    """A capability for one embedded scene tab."""

    view_id: str
    role: str
    created: float


class ViewRegistry:
    """Issued view ids, each bound to a role, expiring after ``ttl`` seconds."""

    def __init__(self, ttl: float = VIEW_TTL_S) -> None:
        self._views: dict[str, View] = {}
        self._ttl = ttl
        self._lock = threading.Lock()

    def issue(self, role: str) -> View:
        view = View(secrets.token_urlsafe(24), role, time.time())
        with self._lock:
            now = time.time()
            self._views = {k: v for k, v in self._views.items() if now - v.created < self._ttl}
            self._views[view.view_id] = view
        return view

    def get(self, view_id: str | None) -> View | None:
        if not view_id:
            return None
        with self._lock:
            view = self._views.get(view_id)
        if view is None or time.time() - view.created >= self._ttl:
            return None
        return view


class ViewOut(BaseModel):
    """A scene view granted to a dashboard tab."""

    view_id: str
    role: str
    page: str
    websocket_path: str


class InspectIn(BaseModel):
    """Which mission's map to open."""

    mission_id: str


def _bearer(request: Request) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise HTTPException(401, "missing bearer token")
    return token.strip()


def scene_router(
    get_scene: Callable[[], SceneServer], authorise: Authorise, registry: ViewRegistry | None = None
) -> APIRouter:
    """Routes that embed the scene behind the app's token auth.

    Args:
        get_scene: returns the (started) scene server; called on first use, so an app that
            never shows the scene never starts viser.
        authorise: token -> role, from the server's auth.
        registry: issued views (a fresh one by default).
    """
    views = registry or ViewRegistry()
    router = APIRouter()
    page_cache: dict[tuple[str, bool], tuple[int, dict[str, str], bytes]] = {}

    async def scene_async() -> SceneServer:
        return await asyncio.to_thread(get_scene)

    @router.post("/ui/scene/views", response_model=ViewOut, tags=["ui"])
    async def create_view(request: Request) -> ViewOut:
        """Grant a scene view for the caller's token (its role decides the controls shown)."""
        role = authorise(_bearer(request))
        if role is None:
            raise HTTPException(401, "invalid token")
        await scene_async()
        view = views.issue(role)
        return ViewOut(
            view_id=view.view_id,
            role=role,
            page=f"/viser/?view={view.view_id}",
            websocket_path=f"/viser/ws/{view.view_id}",
        )

    @router.post("/ui/scene/views/{view_id}/inspect", tags=["ui"])
    def inspect(view_id: str, body: InspectIn, request: Request) -> dict[str, object]:
        """Open a completed mission's map in the scene tab owning ``view_id``."""
        scene = get_scene()
        if authorise(_bearer(request)) is None:
            raise HTTPException(401, "invalid token")
        if views.get(view_id) is None:
            raise HTTPException(404, "unknown or expired view")
        if body.mission_id not in scene.completed_missions():
            raise HTTPException(404, f"no completed mission {body.mission_id!r} with a map")
        if not scene.open_map_for_view(view_id, body.mission_id):
            raise HTTPException(409, "the scene tab is not connected yet")
        return {"opened": body.mission_id}

    @router.get("/viser/", include_in_schema=False)
    @router.get("/viser/{path:path}", include_in_schema=False)
    async def viser_page(request: Request, path: str = "") -> Response:
        if (
            views.get(request.query_params.get("view")) is None
            and views.get(request.cookies.get("coopsar_view")) is None
        ):
            raise HTTPException(401, "open the scene from the dashboard (missing or expired view)")
        gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
        key = (path, gzip_ok)
        if key not in page_cache:
            scene = await scene_async()
            async with httpx.AsyncClient(timeout=30.0) as client:
                req = client.build_request(
                    "GET",
                    f"http://127.0.0.1:{scene.port}/{path}",
                    headers={"accept-encoding": "gzip" if gzip_ok else "identity"},
                )
                r = await client.send(req, stream=True)
                body = b"".join([chunk async for chunk in r.aiter_raw()])
                await r.aclose()
            keep = ("content-type", "content-encoding")
            page_cache[key] = (r.status_code, {k: v for k, v in r.headers.items() if k.lower() in keep}, body)
        status, headers, body = page_cache[key]
        if status != 200:
            page_cache.pop(key, None)
        resp = Response(content=body, status_code=status, headers=headers)
        view_id = request.query_params.get("view")
        if view_id:
            resp.set_cookie("coopsar_view", view_id, httponly=True, samesite="strict", path="/viser")
        return resp

    @router.websocket("/viser/ws/{view_id}")
    async def viser_socket(ws: WebSocket, view_id: str) -> None:
        view = views.get(view_id)
        if view is None:
            await ws.close(code=4401, reason="unknown or expired view")
            return
        offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        subprotocol = next((p for p in offered if p.startswith("viser-v")), None)
        await ws.accept(subprotocol=subprotocol)
        try:
            scene = await scene_async()
            upstream = await _open_upstream(scene, view.role, view_id, subprotocol)
        except Exception as exc:
            log.warning("cannot reach the scene server: %s", exc)
            await ws.close(code=1011, reason="scene server unavailable")
            return
        await _relay(ws, upstream)

    return router


async def _open_upstream(scene: SceneServer, role: str, view_id: str, subprotocol: str | None) -> ClientConnection:
    """Connect to viser while holding the scene's hand-off, so this connection gets ``role``.

    viser registers a client only after its first camera message, which the browser sends
    through the relay; the hand-off is released by a background task once the scene has
    claimed the connection (or after its timeout).
    """
    pending = scene.expect_connection(role, view_id)
    await asyncio.to_thread(pending.__enter__)
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{scene.port}",
            subprotocols=[subprotocol] if subprotocol else None,  # type: ignore[list-item]
            max_size=_MAX_FRAME,
            compression=None,
            open_timeout=10,
        )
    except BaseException:
        pending.__exit__(None, None, None)
        raise

    async def release() -> None:
        try:
            if await asyncio.to_thread(pending.wait_claimed) is None:
                log.warning("scene connection for view %s was not claimed in time", view_id[:6])
        finally:
            pending.__exit__(None, None, None)

    task = asyncio.get_running_loop().create_task(release())
    _background.add(task)
    task.add_done_callback(_background.discard)
    return upstream


_background: set[asyncio.Task[None]] = set()


async def _relay(ws: WebSocket, upstream: ClientConnection) -> None:
    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, websockets.ConnectionClosed):
        pass
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        with contextlib.suppress(Exception):
            await ws.close()
