"""Post-flight inspection: the merged map, each UAV's cloud and trajectory, loaded once.

Large maps (a million points and more) are sent once, re-centred on their mean and in
float32, so the browser keeps millimetre precision. Switching layers on and off and
changing the point size only update properties; colouring (by height, by UAV, or by the
stored normal: the view direction of each point) re-sends colours, never positions.
:meth:`MapView.pick` finds the map point a click ray passes nearest to (for measuring),
:meth:`MapView.bounds` the box that frames the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import viser
from numpy.typing import NDArray

from web.scene.colors import height_colors, uav_color

ColorMode = Literal["height", "uav", "normal"]


@dataclass
class MissionMap:
    """Everything inspection shows for one mission.

    Attributes:
        mission_id: the mission the map belongs to.
        merged: ``(N, 3)`` merged map points, world frame.
        per_uav: each UAV's own cloud, ``(M, 3)``.
        trajectories: each UAV's flown positions over time, ``(T, 3)``.
        uav_order: UAV ids in scenario order (fixes their colours).
        normals: per layer (``merged``, ``uav:<id>``) the unit normal of each point, when stored.
        source: ``stored`` (the merged map files) or ``scans`` (the live scan clouds).
    """

    mission_id: str
    merged: NDArray[np.floating]
    per_uav: dict[str, NDArray[np.floating]] = field(default_factory=dict)
    trajectories: dict[str, NDArray[np.floating]] = field(default_factory=dict)
    uav_order: list[str] = field(default_factory=list)
    normals: dict[str, NDArray[np.floating]] = field(default_factory=dict)
    source: str = "scans"

    def color_of(self, uav_id: str) -> tuple[int, int, int]:
        order = self.uav_order or sorted({*self.per_uav, *self.trajectories})
        return uav_color(order.index(uav_id) if uav_id in order else len(order))


def frame_camera(
    lo: NDArray[np.floating], hi: NDArray[np.floating]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Camera position and look-at point that frame the box ``lo``-``hi``: from the south, above."""
    centre = (np.asarray(lo, dtype=np.float64) + np.asarray(hi, dtype=np.float64)) / 2.0
    span = float(max(*(np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)), 1.0))
    look_at = (float(centre[0]), float(centre[1]), float(centre[2]))
    return (look_at[0], look_at[1] - 0.9 * span, look_at[2] + 0.9 * span), look_at


def _recentre(points: NDArray[np.floating]) -> tuple[NDArray[np.float32], tuple[float, float, float]]:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
    return (pts - centre).astype(np.float32), (float(centre[0]), float(centre[1]), float(centre[2]))


class MapView:
    """One mission's map in a scene (a client's own scene, so inspection is per viewer).

    Args:
        scene: the viser scene (usually ``client.scene``).
        point_size: initial point size, metres.
    """

    def __init__(self, scene: viser.SceneApi, point_size: float = 0.03) -> None:
        self._scene = scene
        self.point_size = point_size
        self.color_mode: ColorMode = "height"
        self.mission: MissionMap | None = None
        self._clouds: dict[str, viser.PointCloudHandle] = {}
        self._raw: dict[str, NDArray[np.floating]] = {}
        self._lines: dict[str, viser.LineSegmentsHandle] = {}
        self.points_sent = 0

    def load(self, mission: MissionMap) -> None:
        """Show ``mission``'s map, replacing any map shown before."""
        self.clear()
        self.mission = mission
        layers = {"merged": mission.merged, **{f"uav:{k}": v for k, v in mission.per_uav.items()}}
        for name, pts in layers.items():
            if len(pts) == 0:
                continue
            local, centre = _recentre(pts)
            self._raw[name] = np.asarray(pts)
            self._clouds[name] = self._scene.add_point_cloud(
                f"/inspect/{name.replace(':', '_')}",
                points=local,
                colors=self._colors(name),
                point_size=self.point_size,
                precision="float32",
                position=centre,
                point_shading="flat",
                visible=self._default_visible(name, mission),
            )
            self.points_sent += len(local)
        for uav_id, traj in mission.trajectories.items():
            t = np.asarray(traj, dtype=np.float32).reshape(-1, 3)
            if len(t) < 2:
                continue
            seg = np.stack([t[:-1], t[1:]], axis=1)
            self._lines[uav_id] = self._scene.add_line_segments(
                f"/inspect/trajectory_{uav_id}", seg, colors=mission.color_of(uav_id), thickness=0.04
            )

    @staticmethod
    def _default_visible(name: str, mission: MissionMap) -> bool:
        """Per-UAV clouds are shown (each can be switched off); the merged map, their union, is
        shown instead only when there are no per-UAV clouds."""
        return name != "merged" or not mission.per_uav

    def _colors(self, name: str) -> NDArray[np.uint8] | tuple[int, int, int]:
        pts = self._raw[name]
        if self.mission is not None and self.color_mode == "normal" and name in self.mission.normals:
            n = np.asarray(self.mission.normals[name], dtype=np.float32)
            return (np.clip(np.abs(n), 0.0, 1.0) * 255).astype(np.uint8)  # x red, y green, z blue
        if self.color_mode != "uav" or name == "merged" or self.mission is None:
            return height_colors(np.asarray(pts)[:, 2])
        return self.mission.color_of(name.split(":", 1)[1])

    def visible_layers(self) -> list[str]:
        return [k for k, h in self._clouds.items() if h.visible]

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Lower and upper corners of the map (1st-99th percentile, so strays do not frame it)."""
        if self.mission is None or not len(self.mission.merged):
            parts = [np.asarray(v) for v in self._raw.values() if len(v)]
            if not parts:
                return None
            pts = np.concatenate(parts)
        else:
            pts = np.asarray(self.mission.merged, dtype=np.float64)
        return np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)

    def pick(
        self, origin: NDArray[np.floating], direction: NDArray[np.floating], radius: float = 0.2
    ) -> NDArray[np.float64] | None:
        """The visible map point nearest the camera among those within ``radius`` of the ray."""
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        best: tuple[float, NDArray[np.float64]] | None = None
        for name in self.visible_layers():
            p = np.asarray(self._raw[name], dtype=np.float64) - o
            t = p @ d
            perp = np.linalg.norm(p - t[:, None] * d, axis=1)
            ok = (t > 0) & (perp <= radius)
            if not ok.any():
                continue
            i = int(np.argmin(np.where(ok, t, np.inf)))
            if best is None or t[i] < best[0]:
                best = (float(t[i]), p[i] + o)
        return None if best is None else best[1]

    @property
    def layers(self) -> list[str]:
        """Layer names: ``merged`` and ``uav:<id>`` for each UAV cloud."""
        return list(self._clouds)

    def set_visible(self, layer: str, visible: bool) -> None:
        if layer in self._clouds:
            self._clouds[layer].visible = visible

    def set_trajectories_visible(self, visible: bool) -> None:
        for h in self._lines.values():
            h.visible = visible

    def set_point_size(self, size: float) -> None:
        self.point_size = float(size)
        for h in self._clouds.values():
            h.point_size = self.point_size

    def set_color_mode(self, mode: ColorMode) -> None:
        """Colour by height (all layers), by UAV (per-UAV layers; the merged map keeps height) or
        by normal (|x| red, |y| green, |z| blue; layers without stored normals keep height)."""
        self.color_mode = mode
        for name, h in self._clouds.items():
            colors = self._colors(name)
            h.colors = (
                colors
                if isinstance(colors, np.ndarray)
                else np.broadcast_to(np.array(colors, dtype=np.uint8), (len(self._raw[name]), 3)).copy()
            )

    def clear(self) -> None:
        for h in (*self._clouds.values(), *self._lines.values()):
            h.remove()
        self._clouds.clear()
        self._lines.clear()
        self._raw.clear()
        self.mission = None
