"""Search during the mission, as the scans stream in, and once more on the final map.

Each UAV's voxel cloud (:class:`gcs.mapping.ingest.MapBuilder`, its odometry frame) is
placed in the world by its prior (its home pose: before the mission-end merge that is the
best the ground station has; SLAM drift over one flight is centimetres) and searched
(:func:`gcs.search.detect.detect`). The detections go to one :class:`TargetTracker`. At
mission end the merged map is searched as the :data:`gcs.search.fusion.FINAL` source.

Both sensors: a UAV's depth-camera points (:class:`gcs.mapping.ingest.DepthBuilder`, the
same odometry frame) are searched together with its LiDAR cloud, each depth point with the
range it was seen at (the detector's structure tolerance widens with it). At mission end
they are placed by the transform the LiDAR-only merge found for their UAV and added to the
merged map's points (:func:`with_depth`); the map itself never holds them.

Detection takes up to a second on a full cloud, so :meth:`LiveSearch.update` copies the
clouds and searches them in a worker thread (``asyncio.to_thread``; the builder holds its
own lock, so the copy is safe beside the threads that add scans): the event loop that
carries the drone links never waits on it. One update runs at a time; a call while one is
running returns no events.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsar.scenario import Scenario
from gcs.mapping.ingest import DepthBuilder, MapBuilder
from gcs.search.detect import Detection, DetectorConfig, detect
from gcs.search.fusion import FINAL, FusionConfig, TargetTracker, Track

F64 = NDArray[np.float64]

Event = tuple[str, Track]


@dataclass
class SearchTiming:
    """Seconds spent in detection, per pass, for reports."""

    passes: list[tuple[str, float]] = field(default_factory=list)


class LiveSearch:
    """The search of one mission."""

    def __init__(
        self,
        scenario: Scenario,
        priors: dict[str, F64],
        detector: DetectorConfig | None = None,
        fusion: FusionConfig | None = None,
        min_new_points: int = 500,
    ) -> None:
        """
        Args:
            scenario: the building (its structure only is used).
            priors: uav id -> 4x4 pose of its odometry frame in the world.
            detector, fusion: settings.
            min_new_points: a UAV's cloud is searched again once it has grown by this many.
        """
        self.scenario = scenario
        self.priors = priors
        self.detector = detector or DetectorConfig()
        self.tracker = TargetTracker(fusion)
        self.min_new_points = min_new_points
        self.timing = SearchTiming()
        self._searched: dict[str, int] = {}
        self._busy = False

    def search_cloud(
        self, source: str, points: F64, views: F64 | None, t: float, ranges: F64 | None = None
    ) -> list[Event]:
        """Search one world-frame cloud as ``source`` at mission time ``t`` (synchronous);
        ``ranges``: see :func:`gcs.search.detect.detect` (``nan`` for LiDAR points)."""
        t0 = time.perf_counter()
        found: list[Detection] = detect(points, self.scenario, views, self.detector, ranges)
        self.timing.passes.append((source, time.perf_counter() - t0))
        return self.tracker.update(source, found, t)

    def search_uav(
        self, uav: str, points_odom: F64, views_odom: F64, t: float, ranges: F64 | None = None
    ) -> list[Event]:
        """Search one UAV's odometry-frame cloud, placed by its prior."""
        pose = self.priors.get(uav)
        if pose is None:
            raise KeyError(f"no prior pose for UAV {uav!r}")
        pts = points_odom @ pose[:3, :3].T + pose[:3, 3]
        return self.search_cloud(uav, pts, views_odom @ pose[:3, :3].T, t, ranges)

    @staticmethod
    def _size(builder: MapBuilder, depth: DepthBuilder | None, uav: str) -> int:
        return builder.point_count(uav) + (depth.point_count(uav) if depth is not None else 0)

    def due(self, builder: MapBuilder, depth: DepthBuilder | None = None) -> list[str]:
        """The UAVs whose clouds (LiDAR and depth together) have grown enough since they were last searched."""
        uavs = builder.uav_ids() + [
            u for u in (depth.uav_ids() if depth is not None else []) if u not in builder.uav_ids()
        ]
        return [
            u
            for u in uavs
            if u in self.priors and self._size(builder, depth, u) - self._searched.get(u, 0) >= self.min_new_points
        ]

    def snapshot(self, builder: MapBuilder, uav: str, depth: DepthBuilder | None = None) -> tuple[F64, F64, F64 | None]:
        """A copy of one UAV's cloud, views and ranges (its LiDAR points, then its depth
        points; ``nan`` range for LiDAR, ``None`` without depth), marking it searched at its
        current size."""
        self._searched[uav] = self._size(builder, depth, uav)
        pts, views = builder.cloud_and_views(uav)
        if depth is None:
            return np.array(pts, copy=True), np.array(views, copy=True), None
        dp, dv, dr = depth.cloud_views_ranges(uav)
        ranges = np.concatenate([np.full(pts.shape[0], np.nan), depth_ranges(dr)])
        return np.concatenate([pts, dp]), np.concatenate([views, dv]), ranges

    def step(self, builder: MapBuilder, t: float, depth: DepthBuilder | None = None) -> list[Event]:
        """Search every UAV that is :meth:`due` (synchronous: the evaluation's replay)."""
        events: list[Event] = []
        for u in self.due(builder, depth):
            pts, views, ranges = self.snapshot(builder, u, depth)
            events += self.search_uav(u, pts, views, t, ranges)
        return events

    async def update(self, builder: MapBuilder, t: float, depth: DepthBuilder | None = None) -> list[Event]:
        """:meth:`step`, with the searches in a worker thread."""
        if self._busy:
            return []
        self._busy = True
        try:
            return await asyncio.to_thread(self.step, builder, t, depth)
        finally:
            self._busy = False

    def final(
        self,
        points: F64,
        views: F64 | None,
        t: float,
        covered: list[str] | None = None,
        ranges: F64 | None = None,
    ) -> list[Event]:
        """Search the final merged (world-frame) map that holds the clouds of ``covered`` UAVs
        (default: every UAV searched live), with its depth points (:func:`with_depth`) when
        given ``ranges``; the live-only tracks of those UAVs are then superseded."""
        events = self.search_cloud(FINAL, points, views, t, ranges)
        return events + self.tracker.supersede(list(self._searched) if covered is None else covered)


def depth_ranges(ranges: F64, fallback: float = 3.0) -> F64:
    """Depth ranges for the detector: a voxel seen from opposite sides (``nan``: its mean
    view vector cancelled) gets ``fallback``, the stream's far limit (the widest tolerance)."""
    r = np.asarray(ranges, dtype=np.float64)
    return np.where(np.isfinite(r), r, fallback)


def with_depth(
    points: F64, views: F64 | None, depth: DepthBuilder | None, poses: dict[str, F64], uavs: list[str]
) -> tuple[F64, F64 | None, F64 | None]:
    """The final map's search input: the merged (LiDAR) world-frame ``points`` and ``views``,
    then the depth points of each of ``uavs`` placed by its 4x4 pose from the merge
    (``poses``: the transform registration found for that UAV's odometry frame).

    Returns:
        points, views, ranges (``nan`` for the map's points; ``None`` when no depth point
        was added, so the search runs exactly as on the map alone).
    """
    if depth is None:
        return points, views, None
    parts, vparts, rparts = [], [], []
    for u in uavs:
        dp, dv, dr = depth.cloud_views_ranges(u)
        if dp.shape[0] == 0 or u not in poses:
            continue
        pose = np.asarray(poses[u], dtype=np.float64)
        parts.append(dp @ pose[:3, :3].T + pose[:3, 3])
        vparts.append(dv @ pose[:3, :3].T)
        rparts.append(depth_ranges(dr))
    if not parts:
        return points, views, None
    n = points.shape[0]
    v = np.zeros((n, 3)) if views is None else views
    return (
        np.concatenate([points, *parts]),
        np.concatenate([v, *vparts]),
        np.concatenate([np.full(n, np.nan), *rparts]),
    )
