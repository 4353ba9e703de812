"""Per-mission live clouds backed by the durable scan log: what ``runtime.maps`` is.

A :class:`MissionClouds` maps mission id -> :class:`gcs.mapping.ingest.MapBuilder`, like the
plain dict the server used to keep, but every mission with scans in the
:class:`gcs.scanlog.ScanLog` is in it, also after a restart: its builder is rebuilt by
replaying the stored scans, eagerly (:meth:`restore`, at start-up, for the missions that
are live) or on first access (a finished mission someone looks at).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from gcs.mapping.ingest import MapBuilder
from gcs.scanlog import ReplayStats, ScanLog

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Restored:
    """What replaying one mission's scans gave: scans applied, unreadable rows, points, seconds."""

    mission_id: str
    scans: int
    unreadable: int
    points: int
    seconds: float


class MissionClouds:
    """Mission id -> live clouds, loaded from the scan log when not yet in memory.

    Args:
        scans: the durable scan log.
    """

    def __init__(self, scans: ScanLog) -> None:
        self.scans = scans
        self._builders: dict[str, MapBuilder] = {}
        self._on_disk: set[str] = set(scans.missions())
        self._lock = threading.RLock()
        self.restored: dict[str, Restored] = {}

    def restore(self, mission_id: str) -> Restored:
        """Rebuild a mission's clouds from disk (replacing what memory holds)."""
        t0 = time.perf_counter()
        b = MapBuilder()
        stats: list[ReplayStats] = []
        for f in self.scans.replay(mission_id, stats):
            b.add_scan(f.uav_id, f.seq, f.pose, f.points, check_seq=False)
        points = sum(b.point_count(u) for u in b.uav_ids())
        r = Restored(mission_id, stats[0].scans, stats[0].unreadable, points, time.perf_counter() - t0)
        with self._lock:
            self._builders[mission_id] = b
            self.restored[mission_id] = r
        log.info("scans of %s restored: %d scans, %d points in %.2f s", mission_id, r.scans, r.points, r.seconds)
        return r

    def builder(self, mission_id: str) -> MapBuilder:
        """The mission's builder, loaded from disk or created empty (thread-safe)."""
        with self._lock:
            b = self.get(mission_id)
            if b is None:
                b = self._builders[mission_id] = MapBuilder()
            return b

    def get(self, mission_id: str, default: MapBuilder | None = None) -> MapBuilder | None:
        with self._lock:
            b = self._builders.get(mission_id)
            if b is None and mission_id in self._on_disk:
                self.restore(mission_id)
                b = self._builders[mission_id]
            return b if b is not None else default

    def __getitem__(self, mission_id: str) -> MapBuilder:
        b = self.get(mission_id)
        if b is None:
            raise KeyError(mission_id)
        return b

    def __setitem__(self, mission_id: str, builder: MapBuilder) -> None:
        with self._lock:
            self._builders[mission_id] = builder

    def __contains__(self, mission_id: object) -> bool:
        with self._lock:
            return mission_id in self._builders or mission_id in self._on_disk

    def keys(self) -> list[str]:
        with self._lock:
            return sorted(set(self._builders) | self._on_disk)

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def items(self) -> list[tuple[str, MapBuilder]]:
        """Every mission and its builder (loads the ones only on disk)."""
        return [(k, self[k]) for k in self.keys()]

    def loaded(self, mission_id: str) -> bool:
        """True when the mission's clouds are in memory (no replay needed to read them)."""
        with self._lock:
            return mission_id in self._builders
