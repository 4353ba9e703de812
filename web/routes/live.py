"""Websockets: the drone link (``/ws/uav``) and the dashboard's live events (``/ws/events``)."""

from __future__ import annotations

import asyncio
import contextlib
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from web.auth import WebsocketAuthError, websocket_role
from web.link import POLICY_VIOLATION, uav_link
from web.runtime import DashboardClient, Runtime

router = APIRouter()


@router.websocket("/ws/uav")
async def ws_uav(ws: WebSocket) -> None:
    """Drone link: see :mod:`coopsar.protocol` for the messages and :mod:`web.link` for the rules."""
    await uav_link(ws)


@router.websocket("/ws/events")
async def ws_events(ws: WebSocket) -> None:
    """Live events for the dashboard (a bearer header, or a first ``auth`` message).

    Browsers send ``{"type": "auth", "token": ...}`` first (a token in the URL is refused:
    it would be logged). The server then sends ``{"type": "hello", "role": ...}``, the
    recent events, then every new ``{"type": "event", "event": {...}}`` and
    ``{"type": "telemetry", ...}`` frames at ``settings.dashboard_hz``. Later messages from
    the client are ignored.
    """
    runtime: Runtime = ws.app.state.runtime
    await ws.accept()
    try:
        role = await websocket_role(ws)
    except WebsocketAuthError as exc:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            await ws.send_text(json.dumps({"type": "error", "code": "unauthorised", "message": str(exc)}))
            await ws.close(POLICY_VIOLATION, str(exc)[:120])
        return
    client = DashboardClient(role)
    await ws.send_text(json.dumps({"type": "hello", "role": role}))
    for e in runtime.bus.recent(200):
        client.put(json.dumps({"type": "event", "event": e.to_dict()}, default=str))
    runtime.dashboards.add(client)

    async def drain() -> None:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return

    reader = asyncio.create_task(drain())
    try:
        while not reader.done():
            getter = asyncio.create_task(client.queue.get())
            done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if getter in done:
                await ws.send_text(getter.result())
                # Send what queued meanwhile without a task and a wait per frame: at 20 UAVs
                # three dashboards get ~800 frames a second, and the per-frame task was the
                # fan-out's main cost on the event loop (bench server --dashboards).
                for _ in range(client.queue.qsize()):
                    try:
                        text = client.queue.get_nowait()
                    except asyncio.QueueEmpty:
                        break
                    await ws.send_text(text)
            else:
                getter.cancel()
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        runtime.dashboards.discard(client)
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await reader
