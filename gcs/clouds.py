"""Per-mission live clouds backed by the durable scan log: what ``runtime.maps`` is.

A :class:`MissionClouds` maps mission id -> :class:`gcs.mapping.ingest.MapBuilder`, like the
plain dict the server used to keep, but every mission with scans in the
:class:`gcs.scanlog.ScanLog` is in it, also after a restart: its builder is rebuilt by
replaying the stored scans, eagerly (:meth:`restore`, at start-up, for the missions that
are live) or on first access (a finished mission someone looks at).

That builder holds the LiDAR sweeps only: it is what the map merge, the map routes and the
3-D scene read. A mission's depth-camera points (frames marked
:data:`coopsar.protocol.SENSOR_DEPTH`) go to its :meth:`MissionClouds.depth` builder, for
the search; :meth:`MissionClouds.add` routes a frame by its sensor, live and on replay alike.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from coopsar.protocol import ScanFrame
from gcs.mapping.ingest import DepthBuilder, MapBuilder, SensorClouds
from gcs.scanlog import ReplayStats, ScanLog

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Restored:
    """What replaying one mission's scans gave: scans applied, unreadable rows, LiDAR points,
    seconds, and the depth-camera points (the search's, not the map's)."""

    mission_id: str
    scans: int
    unreadable: int
    points: int
    seconds: float
    depth_points: int = 0


class MissionClouds:
    """Mission id -> live clouds, loaded from the scan log when not yet in memory.

    Args:
        scans: the durable scan log.
    """

    def __init__(self, scans: ScanLog) -> None:
        self.scans = scans
        self._builders: dict[str, MapBuilder] = {}
        self._depth: dict[str, DepthBuilder] = {}
        self._on_disk: set[str] = set(scans.missions())
        self._lock = threading.RLock()
        self.restored: dict[str, Restored] = {}

    def restore(self, mission_id: str) -> Restored:
        """Rebuild a mission's clouds from disk (replacing what memory holds)."""
        t0 = time.perf_counter()
        c = SensorClouds()
        stats: list[ReplayStats] = []
        for f in self.scans.replay(mission_id, stats):
            c.add_scan(f.sensor, f.uav_id, f.seq, f.pose, f.points, check_seq=False)
        points = sum(c.lidar.point_count(u) for u in c.lidar.uav_ids())
        depth = sum(c.depth.point_count(u) for u in c.depth.uav_ids())
        r = Restored(mission_id, stats[0].scans, stats[0].unreadable, points, time.perf_counter() - t0, depth)
        with self._lock:
            self._builders[mission_id] = c.lidar
            self._depth[mission_id] = c.depth
            self.restored[mission_id] = r
        log.info(
            "scans of %s restored: %d scans, %d points (%d depth) in %.2f s",
            mission_id,
            r.scans,
            r.points,
            r.depth_points,
            r.seconds,
        )
        return r

    def add(self, mission_id: str, frame: ScanFrame) -> None:
        """Apply one stored scan frame to the mission's clouds of its sensor (thread-safe)."""
        c = SensorClouds(self.builder(mission_id), self.depth(mission_id))
        c.add_scan(frame.sensor, frame.uav_id, frame.seq, frame.pose, frame.points, check_seq=False)

    def depth(self, mission_id: str) -> DepthBuilder:
        """The mission's depth-camera clouds (loaded from disk with the LiDAR's, or created empty)."""
        with self._lock:
            self.get(mission_id)  # a mission only on disk is restored whole
            d = self._depth.get(mission_id)
            if d is None:
                d = self._depth[mission_id] = DepthBuilder()
            return d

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
