"""Each UAV in viser: body and heading axes, label, trail, and planned path."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import viser

from coopsar.scenario import Scenario
from web.scene.colors import RGB, uav_color
from web.scene.config import SceneConfig

_TRAIL_PERIOD_S = 0.2


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about +z."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


def _polyline(points: np.ndarray) -> np.ndarray:
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


@dataclass
class _Uav:
    color: RGB
    frame: viser.FrameHandle
    body: viser.IcosphereHandle
    label: viser.LabelHandle
    trail_points: deque[tuple[float, float, float]]
    trail: viser.LineSegmentsHandle | None = None
    path: viser.LineSegmentsHandle | None = None
    last_trail_send: float = 0.0
    trail_dirty: bool = False
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extra: dict[str, str] = field(default_factory=dict)


class UavView:
    """Poses, trails and planned paths of a scenario's UAVs.

    Poses move every update; trails are re-sent at most every 0.2 s, keeping the last
    ``config.trail_length`` points spaced at least ``config.trail_min_step`` apart.
    """

    def __init__(self, scene: viser.SceneApi, config: SceneConfig) -> None:
        self._scene = scene
        self._config = config
        self._uavs: dict[str, _Uav] = {}
        self._lock = threading.Lock()

    def draw(self, scenario: Scenario) -> None:
        """Create a marker for each UAV at its home pose."""
        with self._lock:
            for u in list(self._uavs.values()):
                for h in (u.frame, u.body, u.label, u.trail, u.path):
                    if h is not None:
                        h.remove()
            self._uavs.clear()
            for i, uav in enumerate(scenario.uavs):
                color = uav_color(i)
                pos = tuple(float(v) for v in uav.home.position)
                frame = self._scene.add_frame(
                    f"/uavs/{uav.id}",
                    axes_length=0.45,
                    axes_radius=0.02,
                    position=pos,
                    wxyz=yaw_wxyz(uav.home.yaw),
                )
                body = self._scene.add_icosphere(f"/uavs/{uav.id}/body", radius=uav.radius * 0.45, color=color)
                label = self._scene.add_label(
                    f"/uavs/{uav.id}/label", uav.id, position=(0.0, 0.0, 0.35), anchor="bottom-center"
                )
                self._uavs[uav.id] = _Uav(color, frame, body, label, deque(maxlen=self._config.trail_length))
                self._uavs[uav.id].position = pos  # type: ignore[assignment]

    def update_pose(self, uav_id: str, position: tuple[float, float, float], yaw: float) -> None:
        """Move a UAV's marker; extend its trail when it has moved far enough."""
        with self._lock:
            u = self._uavs.get(uav_id)
            if u is None:
                return
            pos = (float(position[0]), float(position[1]), float(position[2]))
            u.frame.position = pos
            u.frame.wxyz = yaw_wxyz(float(yaw))
            u.position = pos
            if not u.trail_points or math.dist(u.trail_points[-1], pos) >= self._config.trail_min_step:
                u.trail_points.append(pos)
                u.trail_dirty = True
            now = time.monotonic()
            if u.trail_dirty and now - u.last_trail_send >= _TRAIL_PERIOD_S and len(u.trail_points) >= 2:
                seg = _polyline(np.array(u.trail_points))
                if u.trail is None:
                    u.trail = self._scene.add_line_segments(f"/trails/{uav_id}", seg, colors=u.color, thickness=0.025)
                else:
                    u.trail.points = seg
                    u.trail.colors = np.broadcast_to(np.array(u.color, dtype=np.uint8), seg.shape).copy()
                u.last_trail_send = now
                u.trail_dirty = False

    def set_path(self, uav_id: str, points: list[tuple[float, float, float]]) -> None:
        """Show the planned path (node positions, starting at the UAV) of a UAV; empty clears it."""
        with self._lock:
            u = self._uavs.get(uav_id)
            if u is None:
                return
            if u.path is not None:
                u.path.remove()
                u.path = None
            pts = [u.position, *points] if points else []
            if len(pts) >= 2:
                light = tuple(int(c + (255 - c) * 0.45) for c in u.color)
                u.path = self._scene.add_line_segments(
                    f"/paths/{uav_id}", _polyline(np.array(pts)), colors=light, thickness=0.045
                )

    def trail(self, uav_id: str) -> list[tuple[float, float, float]]:
        """The trail points kept for a UAV (oldest first)."""
        with self._lock:
            u = self._uavs.get(uav_id)
            return list(u.trail_points) if u is not None else []

    def position(self, uav_id: str) -> tuple[float, float, float] | None:
        with self._lock:
            u = self._uavs.get(uav_id)
            return u.position if u is not None else None
