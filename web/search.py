"""The search service of the ground station: live detection during a mission, final detection
on the merged map, target events on the bus, and the operator's reviews.

:func:`attach` (one call in the app factory) creates the :class:`SearchService`, mounts
its routes (:mod:`web.routes.targets`) and subscribes it to the runtime's event bus:

* while a mission runs, every :data:`LIVE_PERIOD_S` seconds the UAV clouds that have grown
  are searched (:class:`gcs.search.live.LiveSearch`, in a worker thread: the drone links'
  event loop never waits on it), each UAV's LiDAR and depth-camera points together;
* on ``map_built`` the merged map is searched once more (the final pass), with the depth
  points of each registered UAV placed by the transform the (LiDAR-only) merge found for it
  (:func:`gcs.search.live.with_depth`);
* every new or changed target is published as ``target_found`` / ``target_updated``, one
  the final map contradicts as ``target_withdrawn`` (the bus persists events in the SQLite
  store and fans them out to the dashboards), and an
  operator's confirm/reject as ``target_reviewed``; a failed search as ``search_failed``
  (warning) so the operator knows the list is stale.

The list of a mission's targets is folded from those stored events, so it survives a
restart and is the same for every client.
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any

import numpy as np

from coopsar.geometry import Boxes, segment_clear
from gcs.mapping.mission import home_priors
from gcs.mission.events import Event
from gcs.search.fusion import FINAL, Track
from gcs.search.live import LiveSearch, with_depth
from web.scene.targets import TargetMarkers

log = logging.getLogger(__name__)

LIVE_PERIOD_S = 5.0
TARGET_EVENTS = ("target_found", "target_updated", "target_withdrawn", "target_reviewed")
#: A confirmed target is offered as a delivery point at the nearest node within this
#: horizontal distance that has a clear line to the point above the target.
DELIVERY_WITHIN_M = 2.5
LANDING_ABOVE_M = 0.2


class SearchService:
    """Per-mission live searches and the published targets."""

    def __init__(self, runtime: Any, app: Any = None) -> None:
        self.rt = runtime
        self.app = app
        self.searches: dict[str, LiveSearch] = {}
        self.markers: TargetMarkers | None = None
        self._marked: str | None = None
        self._live: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ searching
    def search_for(self, mission_id: str) -> LiveSearch:
        if mission_id not in self.searches:
            m = self.rt.missions.get(mission_id)
            scenario = m.scenario if m is not None else self.rt.scenario
            self.searches[mission_id] = LiveSearch(scenario, home_priors(scenario))
        return self.searches[mission_id]

    def publish(self, mission_id: str, events: list[tuple[str, Track]]) -> None:
        for kind, tr in events:
            who = None if tr.first_by == FINAL else tr.first_by
            body = tr.to_json()
            self.rt.bus.publish(kind, mission_id, who, target=body)
            self.mark(mission_id, {**body, "status": "withdrawn"} if kind == "target_withdrawn" else body)

    def mark(self, mission_id: str, target: dict[str, Any]) -> None:
        """Show a target in the 3-D scene when the scene runs (markers of the latest mission only)."""
        ui = getattr(getattr(self.app, "state", None), "ui", None)
        if ui is None or not ui.started:
            return
        if self.markers is None:
            self.markers = TargetMarkers(ui.scene().viser.scene)
        if self._marked != mission_id:
            self.markers.clear()
            self._marked = mission_id
        self.markers.show(target)

    async def search_cloud(
        self,
        mission_id: str,
        source: str,
        points: np.ndarray,
        views: np.ndarray | None,
        t: float,
        covered: list[str] | None = None,
    ) -> list[tuple[str, Track]]:
        """Search one world-frame cloud as ``source`` (a UAV, or :data:`FINAL` holding the
        ``covered`` UAVs' clouds), off the loop, and publish."""
        live = self.search_for(mission_id)
        if source == FINAL:
            events = await asyncio.to_thread(live.final, points, views, t, covered)
        else:
            events = await asyncio.to_thread(live.search_cloud, source, points, views, t)
        self.publish(mission_id, events)
        return events

    async def live_pass(self, mission_id: str) -> None:
        """Search the mission's grown UAV clouds once (skipped while the previous pass runs)."""
        builder = self.rt.maps.get(mission_id)
        if builder is None:
            return
        try:
            depth = self.rt.maps.depth(mission_id)
            events = await self.search_for(mission_id).update(builder, self.rt.clock(), depth)
        except Exception as exc:  # a search must never take the server down; the operator is told
            log.exception("live search of %s failed", mission_id)
            self._failed(mission_id, exc)
            return
        self.publish(mission_id, events)

    async def _live_loop(self) -> None:
        while True:
            await asyncio.sleep(LIVE_PERIOD_S)
            m = self.rt.active
            if m is not None:
                await self.live_pass(m.id)

    async def final_pass(self, mission_id: str) -> None:
        """Search the stored merged map (its normals are the view directions) with the
        registered UAVs' depth points, placed by their merge transforms (``merge.json``)."""
        mm = self.rt.stored_map(mission_id)
        if mm is None:
            return
        try:
            points, views = await asyncio.to_thread(_read_with_normals, str(mm.merged_ply))
            frames = mm.record.get("frames", {})
            covered = [u for u, f in frames.items() if isinstance(f, dict) and f.get("registered")]
            poses = {u: np.asarray(frames[u]["pose_matrix"], dtype=np.float64) for u in covered}

            def with_depth_points() -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
                # in the worker thread: a mission only on disk is replayed here, not on the loop
                depth = self.rt.maps.depth(mission_id) if mission_id in self.rt.maps else None
                return with_depth(points, views, depth, poses, covered)

            points, views, ranges = await asyncio.to_thread(with_depth_points)
            live = self.search_for(mission_id)
            events = await asyncio.to_thread(live.final, points, views, self.rt.clock(), covered, ranges)
            self.publish(mission_id, events)
        except Exception as exc:
            log.exception("final search of %s failed", mission_id)
            self._failed(mission_id, exc)

    def _failed(self, mission_id: str, exc: Exception) -> None:
        error = f"{type(exc).__name__}: {exc}"
        self.rt.bus.publish("search_failed", mission_id, None, severity="warning", error=error)

    def on_event(self, event: Event) -> None:
        loop = self.rt.loop
        if loop is None or not loop.is_running():
            return
        if event.kind == "mission_state" and event.data.get("to") == "running" and self._live is None:
            self._live = loop.create_task(self._live_loop())
            self.rt._tasks.append(self._live)
        elif event.kind == "map_built" and event.mission_id:
            self.rt._tasks.append(loop.create_task(self.final_pass(event.mission_id)))

    # ------------------------------------------------------------------ the list
    def targets(self, mission_id: str) -> list[dict[str, Any]]:
        """The mission's targets folded from the stored events (latest state, reviews applied)."""
        out: dict[str, dict[str, Any]] = {}
        for e in self.rt.store.events(mission_id, limit=1_000_000, kinds=TARGET_EVENTS):
            if e.kind == "target_reviewed":
                tid = e.data.get("target_id")
                if tid in out:
                    out[tid]["status"] = e.data.get("status")
                    out[tid]["reviewed_by"] = e.data.get("by")
                    out[tid]["note"] = e.data.get("note", "")
                continue
            tr = dict(e.data.get("target", {}))
            if not tr.get("id"):
                continue
            if e.kind == "target_withdrawn":
                out.pop(tr["id"], None)
                continue
            prev = out.get(tr["id"], {})
            for keep in ("status", "reviewed_by", "note"):
                if keep in prev:
                    tr[keep] = prev[keep]
            out[tr["id"]] = tr
        listed = list(out.values())
        for tr in listed:
            tr["delivery"] = self.delivery_point(tr) if tr.get("status") == "confirmed" else None
        return listed

    def review(self, mission_id: str, target_id: str, status: str, by: str, note: str = "") -> dict[str, Any]:
        """Confirm or reject a target (persisted as a ``target_reviewed`` event).

        Raises:
            KeyError: no such target in that mission.
        """
        if not any(t["id"] == target_id for t in self.targets(mission_id)):
            raise KeyError(target_id)
        live = self.searches.get(mission_id)
        if live is not None:
            for tr in live.tracker.tracks:
                if tr.id == target_id:
                    tr.status = status
        self.rt.bus.publish("target_reviewed", mission_id, None, target_id=target_id, status=status, by=by, note=note)
        out = next(t for t in self.targets(mission_id) if t["id"] == target_id)
        self.mark(mission_id, out)
        return out

    def delivery_point(self, target: dict[str, Any]) -> dict[str, Any] | None:
        """Where a delivery to this target would land: the nearest graph node in sight of the
        point above it, with the landing height (the target's support plus a margin)."""
        scenario = self.rt.scenario
        pos = np.asarray(target.get("position", ()), dtype=np.float64)
        if pos.shape != (3,):
            return None
        boxes = Boxes.from_scenario(scenario)
        best: tuple[float, str] | None = None
        for n in scenario.graph.nodes:
            d = math.hypot(n.position[0] - pos[0], n.position[1] - pos[1])
            if d > DELIVERY_WITHIN_M or (best is not None and d >= best[0]):
                continue
            above = np.array([pos[0], pos[1], n.position[2]])
            if len(boxes) == 0 or bool(segment_clear(np.array([n.position]), above[None], boxes, 0.0)[0]):
                best = (d, n.id)
        if best is None:
            return None
        return {"node": best[1], "distance_m": round(best[0], 3), "landing_height": round(pos[2] + LANDING_ABOVE_M, 3)}


def _read_with_normals(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(path)
    pts = np.asarray(pcd.points, dtype=np.float64)
    nrm = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
    return pts, nrm


def attach(app: Any, runtime: Any) -> SearchService:
    """Create the service, subscribe it to the bus and mount its routes."""
    from web.routes import targets

    svc = SearchService(runtime, app)
    runtime.search = svc
    runtime.bus.subscribe(svc.on_event)
    app.include_router(targets.router)
    return svc
