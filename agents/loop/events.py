"""The onboard event log: one JSON object per line, the demo's second witness besides the server."""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO


class EventLog:
    """One JSON object per line (``{"event": ..., "uav": ..., "t": ..., "wall": ...}``) for the demo and logs."""

    def __init__(self, uav_id: str, stream: TextIO | None = None) -> None:
        self.uav_id = uav_id
        self.stream = stream if stream is not None else sys.stdout
        self.events: list[dict[str, Any]] = []
        self.context: Callable[[], dict[str, Any]] = dict
        self._lock = threading.Lock()

    def __call__(self, event: str, t: float, **fields: Any) -> None:
        rec = {
            "event": event,
            "uav": self.uav_id,
            "t": round(t, 3),
            "wall": round(time.time(), 3),
            **self.context(),
            **fields,
        }
        with self._lock:
            self.events.append(rec)
            self.stream.write(json.dumps(rec) + "\n")
            self.stream.flush()
