"""The drone link websocket (``/ws/uav``): hello, then typed JSON messages and binary scans.

One coroutine reads the socket and one writes it (from the link's queue), so replies to
one UAV and pushes caused by another (a synchronised landing, a reassignment) never
interleave mid-frame. Every bad frame gets an :class:`~coopsar.protocol.Error` naming the
problem and the connection carries on; only a refused hello (wrong token, wrong version,
unknown UAV, a second connection for a connected UAV) closes it, with the reason both in
the error and in the close frame. The outbound queue is bounded (``link_queue_max``): a UAV
that stops reading has frames dropped and, once its queue stayed full for
``link_queue_grace_s``, its link is closed with the reason and a ``link_overflow`` event.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import sqlite3
import time

from fastapi import WebSocket, WebSocketDisconnect
from starlette.websockets import WebSocketState

from coopsar import protocol as proto
from gcs.mission import MissionInputError
from gcs.scanlog import SeqConflict
from web.runtime import Link, Runtime

log = logging.getLogger(__name__)

POLICY_VIOLATION = 1008


def _error(code: str, message: str, ref: str | None = None, fatal: bool = False) -> str:
    return proto.encode(proto.Error(code=code, message=message, ref=ref, fatal=fatal))


async def _refuse(ws: WebSocket, code: str, message: str) -> None:
    with contextlib.suppress(Exception):
        await ws.send_text(_error(code, message, "hello", fatal=True))
        await ws.close(POLICY_VIOLATION, f"{code}: {message}"[:120])


async def _hello(ws: WebSocket, runtime: Runtime) -> proto.Hello | None:
    settings = runtime.settings
    try:
        first = await asyncio.wait_for(ws.receive(), timeout=settings.hello_timeout_s)
    except TimeoutError:
        await _refuse(ws, "not_hello", f"no hello within {settings.hello_timeout_s} s")
        return None
    if first.get("type") == "websocket.disconnect":
        return None
    text = first.get("text")
    if text is None:
        await _refuse(ws, "not_hello", "the first message must be a JSON hello, not a binary frame")
        return None
    try:
        msg = proto.parse_uav_message(text)
    except proto.ProtocolError as exc:
        await _refuse(ws, "not_hello" if exc.code == "unknown_type" else exc.code, exc.message)
        return None
    if not isinstance(msg, proto.Hello):
        await _refuse(ws, "not_hello", f"the first message must be 'hello', got {msg.type!r}")
        return None
    if msg.version != proto.PROTOCOL_VERSION:
        await _refuse(
            ws,
            "bad_version",
            f"protocol version {msg.version} is not supported; the server speaks {proto.PROTOCOL_VERSION}",
        )
        return None
    if msg.uav_id not in {u.id for u in runtime.scenario.uavs}:
        await _refuse(ws, "unknown_uav", f"UAV {msg.uav_id!r} is not in scenario {runtime.scenario.name!r}")
        return None
    expected = settings.uav_tokens.get(msg.uav_id)
    if expected is None or not secrets.compare_digest(msg.token.encode(), expected.encode()):
        await _refuse(ws, "bad_token", f"wrong or missing link token for {msg.uav_id!r}")
        return None
    if msg.uav_id in runtime.links:
        await _refuse(ws, "duplicate_connection", f"{msg.uav_id!r} is already connected; close that link first")
        return None
    return msg


async def _writer(ws: WebSocket, link: Link) -> None:
    while True:
        text = await link.queue.get()
        await ws.send_text(text)


def _handle_text(runtime: Runtime, link: Link, text: str) -> None:
    t0 = time.perf_counter()
    kind = "invalid"
    try:
        kind = _dispatch_text(runtime, link, text)
    finally:
        runtime.record_timing(kind, time.perf_counter() - t0)


def _dispatch_text(runtime: Runtime, link: Link, text: str) -> str:
    try:
        msg = proto.parse_uav_message(text)
    except proto.ProtocolError as exc:
        link.errors += 1
        runtime.reply_text(link, _error(exc.code, exc.message, exc.ref))
        return "invalid"
    try:
        out = runtime.handle_uav_message(link.uav_id, msg)
    except MissionInputError as exc:
        link.errors += 1
        runtime.reply_text(link, _error(exc.code, str(exc), msg.type))
        return msg.type
    except Exception as exc:  # the link and the mission must survive a server bug
        log.exception("handling %s from %s failed", msg.type, link.uav_id)
        link.errors += 1
        runtime.reply_text(link, _error("internal", f"server error handling {msg.type!r}: {exc}", msg.type))
        return msg.type
    runtime.send(out)
    return msg.type


def _refuse_scan(runtime: Runtime, link: Link, code: str, message: str, seq: int | None) -> None:
    """Answer a scan that is not stored with an error naming it, and tell the operator."""
    link.errors += 1
    runtime.counters["scans_refused"] += 1
    runtime.send_text(link, proto.encode(proto.Error(code=code, message=message, ref="scan", seq=seq)))
    mission_id = runtime.active.id if runtime.active else None
    # the disk refusing a scan is critical (the map stops growing); a bad frame is a warning
    kind = "scan_storage_failed" if code in proto.SCAN_RETRY_CODES else "scan_refused"
    runtime.bus.publish(kind, mission_id, link.uav_id, seq=seq, code=code, reason=message)


async def _handle_scan(runtime: Runtime, link: Link, data: bytes) -> None:
    """Store one scan durably (off the event loop), then acknowledge it; or refuse it with its seq.

    The ack is sent only after :meth:`Runtime.store_scan` returned, i.e. once the scan is in
    the segment file and its index row is committed, so an acknowledged scan survives a crash.
    """
    try:
        frame = proto.decode_scan(data, runtime.settings.max_scan_bytes)
    except proto.ProtocolError as exc:
        _refuse_scan(runtime, link, exc.code, exc.message, exc.seq)
        return
    if frame.uav_id != link.uav_id:
        _refuse_scan(runtime, link, "bad_frame", f"scan says uav {frame.uav_id!r} on {link.uav_id!r}'s link", frame.seq)
        return
    limit = runtime.settings.max_coordinate_m
    if any(abs(v) > limit for v in frame.pose[:3]):
        _refuse_scan(runtime, link, "bad_frame", f"scan pose {frame.pose[:3]} is more than {limit} m out", frame.seq)
        return
    mission_id = runtime.scan_key()
    try:
        done = await asyncio.to_thread(runtime.store_scan, mission_id, frame, data)
    except SeqConflict as exc:
        _refuse_scan(runtime, link, "seq_conflict", str(exc), frame.seq)
        return
    except (OSError, sqlite3.Error) as exc:
        log.error("scan %s of %s not stored: %s", frame.seq, link.uav_id, exc)
        _refuse_scan(runtime, link, "storage", f"scan not stored, send it again later: {exc}", frame.seq)
        return
    except ValueError as exc:  # stored, but the live cloud refused it (the replay will say so too)
        log.error("scan %s of %s stored but not applied: %s", frame.seq, link.uav_id, exc)
        _refuse_scan(runtime, link, "bad_frame", str(exc), frame.seq)
        return
    link.scans += 1
    runtime.counters["scans"] += 1
    if done.duplicate:
        runtime.counters["scans_duplicate"] += 1
    runtime.send_text(link, proto.encode(proto.ScanAck(seq=frame.seq, stored=True, duplicate=done.duplicate)))


async def _read_frames(ws: WebSocket, runtime: Runtime, link: Link) -> None:
    """Handle the UAV's frames until it disconnects."""
    max_text = runtime.settings.max_text_bytes
    while True:
        frame = await ws.receive()
        if frame["type"] == "websocket.disconnect":
            return
        link.received += 1
        if frame.get("text") is not None:
            text: str = frame["text"]
            if len(text) > max_text:
                link.errors += 1
                runtime.send_text(link, _error("oversized", f"message of {len(text)} bytes exceeds {max_text}"))
                continue
            _handle_text(runtime, link, text)
        elif frame.get("bytes") is not None:
            await _handle_scan(runtime, link, frame["bytes"])


async def _run_link(ws: WebSocket, runtime: Runtime, link: Link, writer: asyncio.Task[None]) -> str:
    """Read and write until one side ends; returns the reason the link closes.

    Three things end a link: the UAV closes (or its socket fails), a send fails, or the
    outbound queue stayed full (:meth:`Runtime.send_text`), i.e. the UAV does not read.
    """
    reader = asyncio.create_task(_read_frames(ws, runtime, link))
    overflow = asyncio.create_task(link.overflowed.wait())
    try:
        done, _ = await asyncio.wait({reader, writer, overflow}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in (reader, overflow):
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
    if overflow in done:
        return link.close_reason or "outbound queue full"
    if reader in done:
        exc = reader.exception()
        if exc is not None and not isinstance(exc, WebSocketDisconnect):
            log.error("drone link %s failed", link.uav_id, exc_info=exc)
            return f"link error: {exc}"
        return "closed by UAV"
    return "send failed"


async def uav_link(ws: WebSocket) -> None:
    """Serve one UAV's websocket until it closes."""
    runtime: Runtime = ws.app.state.runtime
    await ws.accept()
    hello = await _hello(ws, runtime)
    if hello is None:
        return
    remote = f"{ws.client.host}:{ws.client.port}" if ws.client else ""
    link = Link(hello.uav_id, asyncio.Queue(), time.time(), remote)
    runtime.send(runtime.link_opened(link))
    with contextlib.suppress(Exception):  # a lost write is reported (store_write_failed) by the store
        await runtime.store.written()  # the welcome states the mission as stored (a rejoin included)
    await ws.send_text(proto.encode(runtime.welcome(hello.uav_id)))
    writer = asyncio.create_task(_writer(ws, link))
    reason = "closed by UAV"
    try:
        reason = await _run_link(ws, runtime, link, writer)
    finally:
        link.closing = True
        runtime.link_closed(link, reason)
        # Flush what is queued (a final error or ack) before closing, unless the UAV does not read.
        while link.close_reason is None and not link.queue.empty() and not writer.done():
            await asyncio.sleep(0)
        writer.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await writer
        if ws.application_state != WebSocketState.DISCONNECTED:
            with contextlib.suppress(Exception):
                code = POLICY_VIOLATION if link.close_reason else 1000
                await asyncio.wait_for(ws.close(code, (link.close_reason or "")[:120]), timeout=2.0)
