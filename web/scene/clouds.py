"""Live LiDAR clouds, sent incrementally: each scan becomes its own small scene node.

Re-sending a growing cloud on every scan would cost O(total points) per scan. Here each
scan adds one node holding only its points (re-centred so float16 keeps millimetre
precision); every ``cloud_chunk_merge`` scans the oldest chunks are folded into one block
node (each point is sent at most twice) and, past ``cloud_max_points``, the oldest blocks
are dropped, so the browser holds a bounded number of nodes and points.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import viser
from numpy.typing import NDArray

from web.scene.config import SceneConfig

RGB = tuple[int, int, int]


@dataclass
class _Piece:
    handle: viser.PointCloudHandle
    points: NDArray[np.float32]


@dataclass
class _UavCloud:
    color: RGB
    chunks: deque[_Piece] = field(default_factory=deque)
    blocks: deque[_Piece] = field(default_factory=deque)
    seq: int = 0
    visible: bool = True
    sent_points: int = 0

    @property
    def held_points(self) -> int:
        return sum(len(p.points) for p in self.chunks) + sum(len(p.points) for p in self.blocks)


def _centred(points: NDArray[np.floating]) -> tuple[NDArray[np.float32], tuple[float, float, float]]:
    centre = points.mean(axis=0)
    return (points - centre).astype(np.float32), (float(centre[0]), float(centre[1]), float(centre[2]))


class LiveClouds:
    """Per-UAV live point clouds in a viser scene."""

    def __init__(self, scene: viser.SceneApi, config: SceneConfig, point_size: float = 0.03) -> None:
        self._scene = scene
        self._config = config
        self._clouds: dict[str, _UavCloud] = {}
        self._lock = threading.Lock()
        self.point_size = point_size

    def add_uav(self, uav_id: str, color: RGB) -> None:
        with self._lock:
            self._clouds.setdefault(uav_id, _UavCloud(color))

    def add_scan(self, uav_id: str, points: NDArray[np.floating]) -> int:
        """Add one scan (``(N, 3)`` world points) of a UAV; returns the points sent now."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            return 0
        with self._lock:
            cloud = self._clouds.setdefault(uav_id, _UavCloud((200, 200, 200)))
            local, centre = _centred(pts)
            handle = self._scene.add_point_cloud(
                f"/live/{uav_id}/s{cloud.seq:07d}",
                points=local,
                colors=cloud.color,
                point_size=self.point_size,
                precision="float16",
                position=centre,
                visible=cloud.visible,
            )
            cloud.seq += 1
            cloud.chunks.append(_Piece(handle, pts.astype(np.float32)))
            cloud.sent_points += len(pts)
            if len(cloud.chunks) >= self._config.cloud_chunk_merge:
                self._merge(uav_id, cloud)
            while cloud.blocks and cloud.held_points > self._config.cloud_max_points:
                cloud.blocks.popleft().handle.remove()
            return len(pts)

    def _merge(self, uav_id: str, cloud: _UavCloud) -> None:
        pieces = list(cloud.chunks)
        cloud.chunks.clear()
        pts = np.concatenate([p.points for p in pieces])
        local, centre = _centred(pts)
        handle = self._scene.add_point_cloud(
            f"/live/{uav_id}/b{cloud.seq:07d}",
            points=local,
            colors=cloud.color,
            point_size=self.point_size,
            precision="float16",
            position=centre,
            visible=cloud.visible,
        )
        cloud.sent_points += len(pts)
        for p in pieces:
            p.handle.remove()
        cloud.blocks.append(_Piece(handle, pts))

    def set_visible(self, uav_id: str, visible: bool) -> None:
        with self._lock:
            cloud = self._clouds.get(uav_id)
            if cloud is None:
                return
            cloud.visible = visible
            for p in (*cloud.chunks, *cloud.blocks):
                p.handle.visible = visible

    def clear(self) -> None:
        with self._lock:
            for cloud in self._clouds.values():
                for p in (*cloud.chunks, *cloud.blocks):
                    p.handle.remove()
                cloud.chunks.clear()
                cloud.blocks.clear()

    def stats(self, uav_id: str) -> dict[str, int]:
        """Nodes and points held, and points sent so far, for one UAV."""
        with self._lock:
            cloud = self._clouds.get(uav_id)
            if cloud is None:
                return {"nodes": 0, "held_points": 0, "sent_points": 0}
            return {
                "nodes": len(cloud.chunks) + len(cloud.blocks),
                "held_points": cloud.held_points,
                "sent_points": cloud.sent_points,
            }
