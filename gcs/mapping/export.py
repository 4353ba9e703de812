"""Cloud files (PLY, PCD) and the 3-D view's payload.

Files go through open3d, so any viewer (CloudCompare, MeshLab, PCL tools) opens them and
any PLY/PCD from elsewhere can be merged. Colours mark the UAV each point came from.

For the browser's 3-D view: viser sends point positions as float16 by default, which near
x = 10 m has a step of about 8 mm and at 100 m of 6 cm. :func:`view_payload` re-centres the
cloud on its centroid and keeps float32, and :func:`add_to_viser` places it with the node's
``position`` and ``precision="float32"``, so building-scale maps keep millimetre detail.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: RGB per UAV index (colour-blind-safe palette), cycled beyond eight UAVs.
PALETTE: NDArray[np.uint8] = np.array(
    [[0, 114, 178], [230, 159, 0], [0, 158, 115], [204, 121, 167], [86, 180, 233], [213, 94, 0], [240, 228, 66],
     [120, 120, 120]],
    dtype=np.uint8,
)  # fmt: skip

CLOUD_SUFFIXES = (".ply", ".pcd")


def uav_colour(index: int) -> NDArray[np.uint8]:
    """The palette colour of the ``index``-th UAV."""
    return PALETTE[index % len(PALETTE)]


def write_cloud(
    path: str | Path, points: F64, colours: NDArray[np.uint8] | None = None, normals: F64 | None = None
) -> Path:
    """Write ``(N, 3)`` points (optional ``(N, 3)`` uint8 colours and normals) as binary PLY or PCD.

    The file is written under a temporary name and renamed, so a reader never sees half a file.
    Mission maps store each point's view direction (towards the sensor that saw it) as its
    normal, so a stored map can be registered again with oriented normals
    (``coopsar map merge --oriented``).

    Raises:
        ValueError: unknown suffix or mismatched shapes.
        OSError: when the file cannot be written.
    """
    import open3d as o3d

    p = Path(path)
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(f"{p}: cloud files must end in .ply or .pcd")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if colours is not None:
        c = np.asarray(colours)
        if c.shape != pts.shape:
            raise ValueError(f"colours must have shape {pts.shape}, got {c.shape}")
        pcd.colors = o3d.utility.Vector3dVector(c.astype(np.float64) / 255.0)
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != pts.shape:
            raise ValueError(f"normals must have shape {pts.shape}, got {n.shape}")
        pcd.normals = o3d.utility.Vector3dVector(n)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp{p.suffix}")
    if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False, compressed=False):
        raise OSError(f"open3d could not write {p}")
    tmp.replace(p)
    return p


def read_cloud(path: str | Path) -> F64:
    """Read the points of a PLY, PCD (or any format open3d reads) as ``(N, 3)`` float64.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file holds no points (unreadable or not a point cloud).
    """
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file")
    pcd = o3d.io.read_point_cloud(str(p))
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.shape[0] == 0:
        raise ValueError(f"{p}: no points read (not a point cloud open3d can parse, or empty)")
    if not np.isfinite(pts).all():
        pts = pts[np.isfinite(pts).all(axis=1)]
    return pts


def read_normals(path: str | Path) -> F64 | None:
    """The normals stored in a cloud file, ``(N, 3)`` in :func:`read_cloud`'s order, or None.

    Rows :func:`read_cloud` drops (non-finite points) are dropped here too.
    """
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    if not pcd.has_normals():
        return None
    pts = np.asarray(pcd.points, dtype=np.float64)
    nrm = np.asarray(pcd.normals, dtype=np.float64)
    keep = np.isfinite(pts).all(axis=1)
    return np.nan_to_num(nrm[keep])


@dataclass(frozen=True)
class ViewCloud:
    """A cloud ready for the 3-D view: float32 offsets from a float64 centre.

    Attributes:
        centre: ``(3,)`` float64 world position of the cloud's origin.
        points: ``(N, 3)`` float32 positions relative to ``centre``.
        colours: ``(N, 3)`` uint8.
    """

    centre: F64
    points: NDArray[np.float32]
    colours: NDArray[np.uint8]

    def world(self) -> F64:
        """The points back in world coordinates."""
        return self.points.astype(np.float64) + self.centre


def view_payload(
    points: F64, colours: NDArray[np.uint8] | None = None, max_points: int = 300_000, seed: int = 0
) -> ViewCloud:
    """Re-centre (and, above ``max_points``, evenly thin) a cloud for the browser."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    col = np.full((pts.shape[0], 3), 200, np.uint8) if colours is None else np.asarray(colours, np.uint8)
    if pts.shape[0] > max_points:
        keep = np.random.default_rng(seed).choice(pts.shape[0], max_points, replace=False)
        keep.sort()
        pts, col = pts[keep], col[keep]
    centre = pts.mean(axis=0) if pts.shape[0] else np.zeros(3)
    return ViewCloud(centre, (pts - centre).astype(np.float32), col)


def add_to_viser(scene: Any, name: str, cloud: ViewCloud, point_size: float = 0.03) -> Any:
    """Add a :class:`ViewCloud` to a viser scene at full float32 precision.

    Args:
        scene: a ``viser`` ``SceneApi`` (``server.scene``); any object with ``add_point_cloud``.
        name: scene node name.
        cloud: from :func:`view_payload`.
        point_size: metres.
    """
    return scene.add_point_cloud(
        name,
        points=cloud.points,
        colors=cloud.colours,
        point_size=point_size,
        precision="float32",
        position=tuple(float(v) for v in cloud.centre),
    )
