"""Resource bounds in front of the app: request body size and HTTP head deadline.

* :class:`BodyLimit` (ASGI middleware) refuses a request body over ``max_bytes`` with 413
  *before* anything reads it, so authentication cannot be outrun by a huge upload: a
  declared ``Content-Length`` over the limit is refused at once, and a streamed (chunked)
  body is counted as it arrives and cut off at the limit.
* :class:`HeadTimeoutProtocol` (uvicorn's h11 protocol) closes a connection that has not
  sent a complete request head within ``head_timeout_s`` of its first byte (or of
  connecting), so half-open requests cannot pile up (slowloris). Idle keep-alive
  connections are closed by uvicorn's ``timeout_keep_alive``; the head size by
  ``h11_max_incomplete_event_size``; the number of connections by ``limit_concurrency``.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

Scope = dict[str, Any]
Message = dict[str, Any]


class BodyLimit:
    """ASGI middleware: HTTP request bodies over ``max_bytes`` get 413 (websockets pass through)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            await self._refuse(send, f"request body of {declared} bytes exceeds the {self.max_bytes}-byte limit")
            return
        seen = 0
        started = refused = False

        async def counted_receive() -> Message:
            nonlocal seen, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # Answer now and tell the app the client left: it stops reading, and
                    # the close header makes uvicorn drop the connection with the rest unread.
                    refused = True
                    if not started:
                        await self._refuse(send, f"request body exceeds the {self.max_bytes}-byte limit")
                    return {"type": "http.disconnect"}
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 was the response
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except Exception:
            if not refused:
                raise
            log.debug("app error after a refused body (ignored)", exc_info=True)

    @staticmethod
    async def _refuse(send: Any, detail: str) -> None:
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


class HeadTimeoutProtocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on receiving each request head.

    Subclass with :func:`head_timeout_protocol` to set ``head_timeout_s``.
    """

    head_timeout_s: float = 10.0
    _head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self._waiting_for_head():
            self._arm_head_timer()
        else:
            self._cancel_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_timer()
        super().connection_lost(exc)

    def _waiting_for_head(self) -> bool:
        if self.transport.is_closing() or self.transport.get_protocol() is not self:
            return False  # closed, or upgraded to a websocket
        return self.conn.their_state == h11.IDLE and (self.cycle is None or self.cycle.response_complete)

    def _arm_head_timer(self) -> None:
        if self._head_timer is None:
            self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_timed_out)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self._waiting_for_head():
            log.debug("closing a connection with no complete request head after %.0f s", self.head_timeout_s)
            self.transport.close()


def head_timeout_protocol(head_timeout_s: float) -> type[HeadTimeoutProtocol]:
    """A :class:`HeadTimeoutProtocol` class with its deadline set (uvicorn's ``http=`` takes a class)."""
    return type("BoundHeadTimeoutProtocol", (HeadTimeoutProtocol,), {"head_timeout_s": head_timeout_s})
