"""Map export: a mission's per-UAV clouds placed in the world frame and written as PLY.

Each UAV's :class:`~gcs.mapping.ingest.MapBuilder` cloud is in its odometry frame (origin
and heading at take-off). The scenario's home pose of that UAV places it in the world
frame: this is the prior the mapping package refines by registration. The export is the
prior-aligned union, written as binary little-endian PLY with a ``uav`` index per point.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from coopsar.scenario import Scenario
from gcs.mapping.ingest import MapBuilder


def odom_to_world(points: NDArray[np.float64], home: tuple[float, float, float], yaw: float) -> NDArray[np.float64]:
    """Rotate by the take-off heading and shift by the take-off position."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ rot.T + np.asarray(home, dtype=np.float64)


def world_cloud(builder: MapBuilder, scenario: Scenario) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """All UAVs' clouds in the world frame, with the index of the UAV of each point."""
    ids = [u.id for u in scenario.uavs]
    parts, owners = [], []
    for uid in builder.uav_ids():
        pts = builder.cloud(uid)
        if uid in ids:
            u = scenario.uav(uid)
            pts = odom_to_world(pts, u.home.position, u.home.yaw)
        parts.append(pts.astype(np.float32))
        owners.append(np.full(len(pts), ids.index(uid) if uid in ids else 255, dtype=np.uint8))
    if not parts:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
    return np.concatenate(parts), np.concatenate(owners)


def write_ply(path: Path, points: NDArray[np.float32], owners: NDArray[np.uint8]) -> Path:
    """Binary PLY with ``x y z`` float32 and ``uav`` uchar per vertex."""
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment coopsar map, world frame ENU metres\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar uav\nend_header\n"
    ).encode()
    rec = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("uav", "u1")])
    if len(points):
        rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
        rec["uav"] = owners
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(header + rec.tobytes())
    tmp.replace(path)
    return path
