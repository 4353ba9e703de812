"""The event bus: every mission transition, assignment, conflict and drop goes through it.

Publishing is synchronous (the server's event loop is single-threaded): each subscriber is
called in turn. The store persists events; the web layer fans them out to dashboard
websockets. A failing subscriber is reported on the log and does not stop the others.

Every event has a severity, ``info``, ``warning`` or ``critical`` (the operator UI shows
the last two as alerts). The severity is a property of the event's kind (:data:`SEVERITY`;
kinds not listed are ``info``), so events written before severities existed, or by a store
that does not keep the field, read back with the right one.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from gcs.mission.records import SEVERITY, Event, Severity, severity_of

log = logging.getLogger(__name__)

Subscriber = Callable[[Event], None]

__all__ = ["SEVERITY", "EventBus", "Severity", "Subscriber", "severity_of"]


class EventBus:
    """Publish/subscribe for :class:`Event` with a bounded in-memory history.

    Args:
        history: how many recent events :meth:`recent` keeps.
        clock: time source for events published without ``t``.
    """

    def __init__(self, history: int = 2000, clock: Callable[[], float] = time.time) -> None:
        self._subs: list[Subscriber] = []
        self._history: deque[Event] = deque(maxlen=history)
        self.clock = clock
        self.published = 0

    def subscribe(self, fn: Subscriber) -> Callable[[], None]:
        """Add a subscriber; returns a function that removes it."""
        self._subs.append(fn)

        def cancel() -> None:
            if fn in self._subs:
                self._subs.remove(fn)

        return cancel

    def publish(self, kind: str, mission_id: str | None = None, uav_id: str | None = None, /, **data: Any) -> Event:
        """Create and deliver an event."""
        return self.emit(Event(self.clock(), kind, mission_id, uav_id, data))

    def emit(self, event: Event) -> Event:
        """Deliver a ready-made event to every subscriber."""
        self.published += 1
        for fn in list(self._subs):
            try:
                fn(event)
            except Exception:
                log.exception("event subscriber %r failed on %s", fn, event.kind)
        self._history.append(event)
        return event

    def recent(self, limit: int = 200, kind: str | None = None) -> list[Event]:
        """The most recent events, oldest first (optionally of one kind)."""
        items = [e for e in self._history if kind is None or e.kind == kind]
        return items[-limit:]

    def alerts(self, limit: int = 200) -> list[Event]:
        """The most recent warning and critical events, oldest first."""
        return [e for e in self._history if e.severity != "info"][-limit:]
