"""Token-checked reverse proxy of the loopback viser server through the FastAPI app.

viser has no authentication of its own, so it binds to 127.0.0.1 and admits only
connections that present a ticket from :meth:`web.scene.server.SceneServer.admit`, which
only this proxy asks for. Browsers reach it through these routes:

* ``POST /ui/scene/views`` (``Authorization: Bearer <token>``) checks the token and grants
  a view: a public ``view_id`` (a handle, harmless in URLs and logs) plus a secret set as
  an HttpOnly cookie scoped to ``/viser/<view_id>`` (never in a URL, so never logged);
* ``GET /viser/<view_id>/`` serves viser's client page (only with the view's cookie);
* ``WS /viser/<view_id>/ws`` spends the view (single use, within :data:`CONNECT_TTL_S` of
  its grant), obtains a ticket for the view's role and relays viser's websocket. The role is
  bound to that one upstream connection; a reconnect needs a new view from the dashboard;
* ``POST /ui/scene/views/<view_id>/inspect`` opens a completed mission's map in that tab.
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
from pydantic import BaseModel, Field
from websockets.asyncio.client import ClientConnection

from web.scene.replay_view import ReplayPanel
from web.scene.server import TICKET_HEADER, SceneServer
from web.schemas import ErrorOut

log = logging.getLogger(__name__)

Authorise = Callable[[str], str | None]
"""Maps a bearer token to its role (``operator`` or ``viewer``), or None when invalid."""

CONNECT_TTL_S = 60.0
"""A view must be connected within this many seconds of its grant."""
PAGE_TTL_S = 12 * 3600.0
"""How long a view's cookie may load viser's (public, static) client page."""
VIEW_COOKIE = "coopsar_view"
_MAX_FRAME = 256 * 1024 * 1024


@dataclass
class View:
    """One embedded scene tab: a public handle, its secret (the cookie) and its role."""

    view_id: str
    secret: str
    role: str
    created: float
    spent: bool = False


class ViewRegistry:
    """Granted views. A view's websocket may be opened once, within ``connect_ttl`` seconds."""

    def __init__(self, connect_ttl: float = CONNECT_TTL_S, page_ttl: float = PAGE_TTL_S) -> None:
        self._views: dict[str, View] = {}
        self._connect_ttl = connect_ttl
        self._page_ttl = page_ttl
        self._lock = threading.Lock()

    def issue(self, role: str) -> View:
        view = View(secrets.token_urlsafe(9), secrets.token_urlsafe(32), role, time.monotonic())
        with self._lock:
            now = time.monotonic()
            self._views = {k: v for k, v in self._views.items() if now - v.created < self._page_ttl}
            self._views[view.view_id] = view
        return view

    def _match(self, view_id: str, secret: str | None, ttl: float) -> View | None:
        view = self._views.get(view_id)
        if view is None or not secret or time.monotonic() - view.created >= ttl:
            return None
        return view if secrets.compare_digest(view.secret.encode(), secret.encode()) else None

    def page(self, view_id: str, secret: str | None) -> View | None:
        """The view, when ``secret`` is its cookie and the page may still be loaded."""
        with self._lock:
            return self._match(view_id, secret, self._page_ttl)

    def spend(self, view_id: str, secret: str | None) -> View | None:
        """Use the view for its one websocket: None when unknown, wrong, expired or spent."""
        with self._lock:
            view = self._match(view_id, secret, self._connect_ttl)
            if view is None or view.spent:
                return None
            view.spent = True
            return view

    def known(self, view_id: str) -> bool:
        with self._lock:
            return view_id in self._views


class ViewOut(BaseModel):
    """A scene view granted to a dashboard tab."""

    view_id: str
    role: str
    page: str
    websocket_path: str


class InspectIn(BaseModel):
    """Which mission's map to open."""

    mission_id: str


class ReplayIn(BaseModel):
    """Which past (ended) mission's flight to replay."""

    mission_id: str


class ReplayOut(BaseModel):
    """What a scene tab's replay shows now (``mission_id`` None: no replay open).

    ``markers`` are the positions of the drawn UAV markers (world frame, m) and ``points``
    the cloud points drawn, both read from the scene the server holds for that tab.
    """

    mission_id: str | None = None
    t: float | None = Field(None, description="time on the timeline, s since the mission's first event")
    duration: float | None = Field(None, description="length of the timeline, s")
    points: int = Field(0, description="cloud points drawn now (scans stored up to t)")
    total_points: int = Field(0, description="cloud points at the end of the timeline")
    scans: dict[str, int] = Field(default_factory=dict, description="scans stored up to t, per UAV")
    markers: dict[str, list[float]] = Field(default_factory=dict, description="UAV marker positions, m")
    yaw: dict[str, float] = Field(default_factory=dict, description="UAV headings, rad")
    paths: dict[str, list[str]] = Field(default_factory=dict, description="planned nodes not yet reached")
    nodes: dict[str, str] = Field(default_factory=dict, description="node -> assigned or visited")
    done: int = 0
    tasks: int = 0
    playing: bool = False
    speed: str = "1x"
    live_clouds_shown: bool = Field(True, description="the scene's live clouds are drawn (hidden during a replay)")
    live_clouds_switch: bool = Field(True, description="the live clouds' own switch, applied once no replay is open")


def _bearer(request: Request) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
    return token.strip()


def scene_router(
    get_scene: Callable[[], SceneServer], authorise: Authorise, registry: ViewRegistry | None = None
) -> APIRouter:
    """Routes that embed the scene behind the app's token auth.

    Args:
        get_scene: returns the (started) scene server; called on first use, so an app that
            never shows the scene never starts viser.
        authorise: token -> role, from the server's auth.
        registry: granted views (a fresh one by default).
    """
    views = registry or ViewRegistry()
    router = APIRouter()
    page_cache: dict[tuple[str, bool], tuple[int, dict[str, str], bytes]] = {}

    async def scene_async() -> SceneServer:
        return await asyncio.to_thread(get_scene)

    @router.post("/ui/scene/views", response_model=ViewOut, tags=["ui"], responses={401: {"model": ErrorOut}})
    async def create_view(request: Request, response: Response) -> ViewOut:
        """Grant a scene view for the caller's token (its role decides the controls shown).

        The view's secret comes back only as an HttpOnly cookie for ``/viser/<view_id>``.
        """
        role = authorise(_bearer(request))
        if role is None:
            raise HTTPException(401, "invalid token", headers={"WWW-Authenticate": "Bearer"})
        await scene_async()
        view = views.issue(role)
        response.set_cookie(
            VIEW_COOKIE,
            view.secret,
            max_age=int(PAGE_TTL_S),
            path=f"/viser/{view.view_id}",
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
        )
        return ViewOut(
            view_id=view.view_id,
            role=role,
            page=f"/viser/{view.view_id}/",
            websocket_path=f"/viser/{view.view_id}/ws",
        )

    @router.post(
        "/ui/scene/views/{view_id}/inspect",
        tags=["ui"],
        responses={
            401: {"model": ErrorOut},
            404: {"model": ErrorOut, "description": "Unknown or expired view"},
            409: {"model": ErrorOut},
            422: {"model": ErrorOut, "description": "The mission named has no completed map"},
        },
    )
    def inspect(view_id: str, body: InspectIn, request: Request) -> dict[str, object]:
        """Open a completed mission's map in the scene tab owning ``view_id``."""
        if authorise(_bearer(request)) is None:
            raise HTTPException(401, "invalid token", headers={"WWW-Authenticate": "Bearer"})
        scene = get_scene()
        if not views.known(view_id):
            raise HTTPException(404, "unknown or expired view")
        if body.mission_id not in scene.completed_missions():
            # the view exists (not a 404 of it): the body names a mission without a map
            raise HTTPException(422, f"no completed mission {body.mission_id!r} with a map")
        if not scene.open_map_for_view(view_id, body.mission_id):
            raise HTTPException(409, "the scene tab is not connected yet")
        return {"opened": body.mission_id}

    def _replay_panel(view_id: str, request: Request) -> ReplayPanel:
        if authorise(_bearer(request)) is None:
            raise HTTPException(401, "invalid token", headers={"WWW-Authenticate": "Bearer"})
        if not views.known(view_id):
            raise HTTPException(404, "unknown or expired view")
        panel = get_scene().replay_panel_for_view(view_id)
        if panel is None:
            raise HTTPException(409, "the scene tab is not connected yet")
        return panel

    @router.post(
        "/ui/scene/views/{view_id}/replay",
        response_model=ReplayOut,
        tags=["ui"],
        responses={
            401: {"model": ErrorOut},
            404: {"model": ErrorOut, "description": "Unknown or expired view"},
            409: {"model": ErrorOut},
            422: {"model": ErrorOut, "description": "The mission named has not ended or cannot be replayed"},
        },
    )
    def open_replay(view_id: str, body: ReplayIn, request: Request) -> ReplayOut:
        """Open a past mission's flight replay (timeline at 0 s) in the scene tab owning ``view_id``."""
        panel = _replay_panel(view_id, request)
        if body.mission_id not in get_scene().replayable_missions():
            raise HTTPException(422, f"no ended mission {body.mission_id!r} in this database")
        panel.refresh()
        panel.mission.value = body.mission_id  # the panel names what it replays
        if not panel.open(body.mission_id):
            raise HTTPException(422, f"the flight of {body.mission_id!r} cannot be replayed: {panel.status.content}")
        return ReplayOut(**panel.describe())

    @router.get(
        "/ui/scene/views/{view_id}/replay",
        response_model=ReplayOut,
        tags=["ui"],
        responses={401: {"model": ErrorOut}, 404: {"model": ErrorOut}, 409: {"model": ErrorOut}},
    )
    def replay_state(view_id: str, request: Request) -> ReplayOut:
        """What the replay of the scene tab owning ``view_id`` shows now (time, points, UAV markers)."""
        return ReplayOut(**_replay_panel(view_id, request).describe())

    @router.get("/viser/{view_id}/", include_in_schema=False)
    async def viser_page(request: Request, view_id: str) -> Response:
        if views.page(view_id, request.cookies.get(VIEW_COOKIE)) is None:
            raise HTTPException(401, "open the scene from the dashboard (missing or expired view)")
        gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
        key = ("", gzip_ok)
        if key not in page_cache:
            scene = await scene_async()
            async with httpx.AsyncClient(timeout=30.0) as client:
                req = client.build_request(
                    "GET",
                    f"http://127.0.0.1:{scene.port}/",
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
        return Response(content=body, status_code=status, headers={**headers, "cache-control": "no-store"})

    @router.websocket("/viser/{view_id}/ws")
    async def viser_socket(ws: WebSocket, view_id: str) -> None:
        view = views.spend(view_id, ws.cookies.get(VIEW_COOKIE))
        if view is None:
            await ws.close(code=4401, reason="unknown, expired or already used view: reopen the scene")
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
    """Connect to viser with a fresh single-use ticket, so this connection (only) gets ``role``."""
    ticket = scene.admit(role, view_id)
    return await websockets.connect(
        f"ws://127.0.0.1:{scene.port}",
        subprotocols=[subprotocol] if subprotocol else None,  # type: ignore[list-item]
        additional_headers={TICKET_HEADER: ticket},
        max_size=_MAX_FRAME,
        compression=None,
        open_timeout=10,
    )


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
