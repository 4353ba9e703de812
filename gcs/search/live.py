"""Search during the mission, as the scans stream in, and once more on the final map.

Each UAV's voxel cloud (:class:`gcs.mapping.ingest.MapBuilder`, its odometry frame) is
placed in the world by its prior (its home pose: before the mission-end merge that is the
best the ground station has; SLAM drift over one flight is centimetres) and searched
(:func:`gcs.search.detect.detect`). The detections go to one :class:`TargetTracker`. At
mission end the merged map is searched as the :data:`gcs.search.fusion.FINAL` source.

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
from gcs.mapping.ingest import MapBuilder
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

    def search_cloud(self, source: str, points: F64, views: F64 | None, t: float) -> list[Event]:
        """Search one world-frame cloud as ``source`` at mission time ``t`` (synchronous)."""
        t0 = time.perf_counter()
        found: list[Detection] = detect(points, self.scenario, views, self.detector)
        self.timing.passes.append((source, time.perf_counter() - t0))
        return self.tracker.update(source, found, t)

    def search_uav(self, uav: str, points_odom: F64, views_odom: F64, t: float) -> list[Event]:
        """Search one UAV's odometry-frame cloud, placed by its prior."""
        pose = self.priors.get(uav)
        if pose is None:
            raise KeyError(f"no prior pose for UAV {uav!r}")
        pts = points_odom @ pose[:3, :3].T + pose[:3, 3]
        return self.search_cloud(uav, pts, views_odom @ pose[:3, :3].T, t)

    def due(self, builder: MapBuilder) -> list[str]:
        """The UAVs whose clouds have grown enough since they were last searched."""
        return [
            u
            for u in builder.uav_ids()
            if u in self.priors and builder.point_count(u) - self._searched.get(u, 0) >= self.min_new_points
        ]

    def snapshot(self, builder: MapBuilder, uav: str) -> tuple[F64, F64]:
        """A copy of one UAV's cloud and views, marking it searched at its current size."""
        self._searched[uav] = builder.point_count(uav)
        pts, views = builder.cloud_and_views(uav)
        return np.array(pts, copy=True), np.array(views, copy=True)

    def step(self, builder: MapBuilder, t: float) -> list[Event]:
        """Search every UAV that is :meth:`due` (synchronous: the evaluation's replay)."""
        events: list[Event] = []
        for u in self.due(builder):
            events += self.search_uav(u, *self.snapshot(builder, u), t)
        return events

    async def update(self, builder: MapBuilder, t: float) -> list[Event]:
        """:meth:`step`, with the searches in a worker thread."""
        if self._busy:
            return []
        self._busy = True
        try:
            return await asyncio.to_thread(self.step, builder, t)
        finally:
            self._busy = False

    def final(self, points: F64, views: F64 | None, t: float, covered: list[str] | None = None) -> list[Event]:
        """Search the final merged (world-frame) map that holds the clouds of ``covered`` UAVs
        (default: every UAV searched live); their live-only tracks are then superseded."""
        events = self.search_cloud(FINAL, points, views, t)
        return events + self.tracker.supersede(list(self._searched) if covered is None else covered)
