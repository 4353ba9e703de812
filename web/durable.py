"""Operator answers wait for the store: an HTTP answer to a command goes out once its writes are durable.

The store commits on its writer thread (:mod:`gcs.store_writer`), so a route returns before
what it changed is on disk. :class:`DurableAnswers` (ASGI middleware) holds back the start
of the response to every request that may change something (any method but GET, HEAD and
OPTIONS) until the writes made so far are committed: an operator who saw "started",
"acknowledged" or "reassigned" can rely on it after a crash. Reads need no wait: the
store's reads already see every write queued before them.
"""

from __future__ import annotations

import contextlib
from typing import Any

from gcs.store import Store

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class DurableAnswers:
    """ASGI middleware: delays ``http.response.start`` of unsafe requests until ``store.written()``."""

    def __init__(self, app: Any, store: Store) -> None:
        self.app = app
        self.store = store

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope.get("method", "GET") in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        store = self.store

        async def send_when_written(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start" and store.pending():
                # a write that failed is reported by the store (store_write_failed); the
                # answer still goes out, with what the server holds in memory
                with contextlib.suppress(Exception):
                    await store.written()
            await send(message)

        await self.app(scope, receive, send_when_written)


__all__ = ["SAFE_METHODS", "DurableAnswers"]
