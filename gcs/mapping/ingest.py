"""Scan ingest: each UAV's LiDAR scans accumulated into a voxel grid in its odometry frame.

A UAV streams 3-D scans (body-frame points plus the SLAM pose at capture, with a sequence
number). :class:`MapBuilder` turns them into one cloud per UAV, in that UAV's odometry
frame (ENU, origin and heading at its take-off), so the clouds can later be registered
into one map (:mod:`gcs.mapping.merge`).

Why a voxel grid: a long flight sees the same walls thousands of times. Each occupied voxel
keeps the running sum and count of the points that fell in it, and its centroid is the map
point, so memory grows with the surface area seen, not with flight time. The grid is
consolidated in batches (vectorised ``np.unique``), not point by point. Each voxel also sums
the unit vectors from its points back to the vehicle that saw them (:meth:`MapBuilder.views`):
registration orients surface normals with them, which tells the two faces of a thin wall
apart (:mod:`gcs.mapping.merge`). Two further bounds
keep memory finite whatever arrives: the set of applied sequence numbers is a sliding window
(scans older than the window are refused as stale), and when a UAV's grid exceeds
``max_voxels`` its voxel size doubles and the grid is re-binned (reported in ``stats``).

Thread safety: every public method takes one lock, so the server's websocket handler can
add scans while a mission-end merge reads the clouds.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsar.protocol import SENSOR_DEPTH, SENSOR_LIDAR, SENSORS

Pose4 = tuple[float, float, float, float]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


@dataclass(frozen=True)
class IngestConfig:
    """Settings of the per-UAV voxel grids.

    Attributes:
        voxel_size: edge of a map voxel in metres (5 cm keeps walls crisp at VLP-16 noise).
        max_range: body-frame returns farther than this are dropped (VLP-16: 100 m spec,
            useful indoors far less).
        min_range: returns closer than this are dropped (the airframe itself, VLP-16 blind zone).
        max_points_per_scan: larger scans are refused (a VLP-16 gives ~29k points a sweep).
        max_voxels: per-UAV cap; beyond it the grid is coarsened (voxel size doubled).
        seq_window: how many recent sequence numbers are remembered for duplicate detection.
        flush_points: pending points that trigger a consolidation of the grid.
        trajectory_step: the kept trajectory gets a new pose after this much motion (m).
    """

    voxel_size: float = 0.05
    max_range: float = 40.0
    min_range: float = 0.3
    max_points_per_scan: int = 200_000
    max_voxels: int = 1_500_000
    seq_window: int = 4096
    flush_points: int = 150_000
    trajectory_step: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.voxel_size) and self.voxel_size > 0.0):
            raise ValueError(f"voxel_size must be a positive number of metres, got {self.voxel_size!r}")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError(f"need 0 <= min_range < max_range, got {self.min_range} and {self.max_range}")
        if self.max_voxels < 1000 or self.seq_window < 1 or self.flush_points < 1:
            raise ValueError("max_voxels must be >= 1000, seq_window and flush_points >= 1")


@dataclass
class _UavGrid:
    voxel_size: float
    keys: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    sums: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    view_sums: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    counts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    pending: list[NDArray[np.float64]] = field(default_factory=list)
    pending_points: int = 0
    seqs: set[int] = field(default_factory=set)
    max_seq: int = -1
    scans: int = 0
    duplicates: int = 0
    stale: int = 0
    points_in: int = 0
    coarsened: int = 0
    trajectory: list[Pose4] = field(default_factory=list)


@dataclass(frozen=True)
class UavMapStats:
    """What one UAV's grid holds (for the UI and the mission record)."""

    uav_id: str
    scans: int
    duplicates: int
    stale: int
    points_in: int
    voxels: int
    voxel_size: float
    coarsened: int


def pack_keys(ijk: NDArray[np.int64]) -> NDArray[np.int64]:
    """Pack ``(N, 3)`` integer voxel indices (each within +-2^20) into one int64 each."""
    u = (ijk + _OFFSET).astype(np.int64)
    if np.any(u < 0) or np.any(u > _MASK):
        raise ValueError("voxel index out of range: the cloud spans more than 2^21 voxels along an axis")
    return (u[:, 0] << (2 * _BITS)) | (u[:, 1] << _BITS) | u[:, 2]


def unpack_keys(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """Inverse of :func:`pack_keys`."""
    return np.stack([(keys >> (2 * _BITS)) & _MASK, (keys >> _BITS) & _MASK, keys & _MASK], axis=1) - _OFFSET


def body_to_odom(pose: Pose4, points: NDArray[np.floating]) -> NDArray[np.float64]:
    """Transform body-frame points into the odometry frame by a 4-DOF pose (x, y, z, yaw).

    Roll and pitch are taken as already compensated (the scan is levelled by the SLAM/IMU
    driver before it is sent), which is what a 4-DOF pose on the wire implies.
    """
    x, y, z, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points, dtype=np.float64)
    out = np.empty_like(p)
    out[:, 0] = c * p[:, 0] - s * p[:, 1] + x
    out[:, 1] = s * p[:, 0] + c * p[:, 1] + y
    out[:, 2] = p[:, 2] + z
    return out


def _bin(values: NDArray[np.float64], weights: NDArray[np.int64], voxel: float, keys_in: NDArray[np.int64] | None):
    """Aggregate ``(N, D)`` rows (xyz first, the key) into voxels: returns keys, weighted sums, counts.

    Each row is weighted by its count (1 for raw points, the voxel count when re-binning
    centroids), so sums divided by counts are the means of all points that fell in a voxel.
    """
    keys = pack_keys(np.floor(values[:, :3] / voxel).astype(np.int64)) if keys_in is None else keys_in
    uniq, inv = np.unique(keys, return_inverse=True)
    w = weights.astype(np.float64)
    sums = np.stack(
        [np.bincount(inv, weights=values[:, d] * w, minlength=uniq.size) for d in range(values.shape[1])], axis=1
    )
    counts = np.bincount(inv, weights=w, minlength=uniq.size).astype(np.int64)
    return uniq, sums, counts


class MapBuilder:
    """Per-UAV voxel-grid clouds built from streamed scans.

    Args:
        voxel_size: voxel edge in metres (overrides ``config.voxel_size``).
        config: the other settings; see :class:`IngestConfig`.

    Example:
        >>> b = MapBuilder(voxel_size=0.05)
        >>> b.add_scan("uav1", 0, (0.0, 0.0, 1.0, 0.0), np.array([[2.0, 0.0, 0.0]], np.float32))
        True
        >>> b.add_scan("uav1", 0, (0.0, 0.0, 1.0, 0.0), np.array([[2.0, 0.0, 0.0]], np.float32))
        False
    """

    def __init__(self, voxel_size: float | None = None, config: IngestConfig | None = None) -> None:
        cfg = config or IngestConfig()
        if voxel_size is not None:
            cfg = IngestConfig(**{**cfg.__dict__, "voxel_size": float(voxel_size)})
        self.config = cfg
        self._grids: dict[str, _UavGrid] = {}
        self._lock = threading.Lock()

    @property
    def voxel_size(self) -> float:
        return self.config.voxel_size

    def add_scan(
        self,
        uav_id: str,
        seq: int,
        pose: tuple[float, float, float, float],
        points: NDArray[np.floating],
        *,
        check_seq: bool = True,
    ) -> bool:
        """Apply one scan to ``uav_id``'s cloud, unless its sequence number was seen already.

        Args:
            uav_id: the UAV that took the scan.
            seq: the scan's sequence number (per UAV, non-negative, normally increasing).
            pose: SLAM pose at capture ``(x, y, z, yaw)`` in that UAV's odometry frame (ENU, rad).
            points: ``(K, 3)`` returns in the body frame (float32 on the wire). Non-finite
                returns and returns outside ``[min_range, max_range]`` are dropped.
            check_seq: de-duplicate by ``seq`` here (sliding window). The server passes False:
                its durable scan log (:mod:`gcs.scanlog`) has already de-duplicated the scan
                on (mission, UAV, seq) without a window, and every scan it stored must be applied.

        Returns:
            True when the scan was applied; False when this ``seq`` was already applied (a
            retransmission) or is older than the duplicate window (stale), so cannot be told apart.

        Raises:
            ValueError: malformed arguments (the message names the bad one).
        """
        if not isinstance(uav_id, str) or not uav_id:
            raise ValueError(f"uav_id must be a non-empty string, got {uav_id!r}")
        if isinstance(seq, bool) or not isinstance(seq, int | np.integer) or seq < 0:
            raise ValueError(f"seq must be a non-negative integer, got {seq!r}")
        seq = int(seq)
        if len(pose) != 4 or not all(math.isfinite(float(v)) for v in pose):
            raise ValueError(f"pose must be 4 finite numbers (x, y, z, yaw), got {pose!r}")
        pose4: Pose4 = (float(pose[0]), float(pose[1]), float(pose[2]), float(pose[3]))
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (K, 3), got {pts.shape}")
        if pts.shape[0] > self.config.max_points_per_scan:
            raise ValueError(f"scan has {pts.shape[0]} points, more than max_points_per_scan")
        if not np.issubdtype(pts.dtype, np.floating):
            raise ValueError(f"points must be floating point, got {pts.dtype}")
        pts = pts.astype(np.float64, copy=False)
        rng = np.sqrt(np.einsum("ij,ij->i", pts, pts))
        keep = np.isfinite(rng) & (rng >= self.config.min_range) & (rng <= self.config.max_range)
        kept = pts[keep]
        world = body_to_odom(pose4, kept)
        # Vectors from each return back to the vehicle, in the odometry frame.
        view = body_to_odom((0.0, 0.0, 0.0, pose4[3]), self._toward_sensor(kept, rng[keep]))
        with self._lock:
            g = self._grids.get(uav_id)
            if g is None:
                g = self._grids[uav_id] = _UavGrid(voxel_size=self.config.voxel_size)
            if check_seq and seq in g.seqs:
                g.duplicates += 1
                return False
            if check_seq and seq <= g.max_seq - self.config.seq_window:
                g.stale += 1
                return False
            if check_seq:
                g.seqs.add(seq)
            if check_seq and seq > g.max_seq:
                g.max_seq = seq
                floor = seq - self.config.seq_window
                if len(g.seqs) > 2 * self.config.seq_window:
                    g.seqs = {s for s in g.seqs if s > floor}
            g.scans += 1
            g.points_in += int(world.shape[0])
            self._extend_trajectory(g, pose4)
            if world.shape[0]:
                g.pending.append(np.concatenate([world, view], axis=1))
                g.pending_points += world.shape[0]
                if g.pending_points >= self.config.flush_points:
                    self._consolidate(g)
            return True

    def _toward_sensor(self, points: NDArray[np.float64], ranges: NDArray[np.float64]) -> NDArray[np.float64]:
        """Body-frame vectors each voxel sums for :meth:`views`: unit vectors back to the vehicle."""
        return -points / np.maximum(ranges, 1e-9)[:, None]

    def _extend_trajectory(self, g: _UavGrid, pose: Pose4) -> None:
        if g.trajectory:
            last = g.trajectory[-1]
            if math.dist(last[:3], pose[:3]) < self.config.trajectory_step:
                return
        g.trajectory.append(pose)
        if len(g.trajectory) > 20_000:
            g.trajectory = g.trajectory[::2]

    def _consolidate(self, g: _UavGrid) -> None:
        if g.pending:
            new = np.concatenate(g.pending)
            nk, ns, nc = _bin(new, np.ones(new.shape[0], np.int64), g.voxel_size, None)
            g.pending, g.pending_points = [], 0
            if g.keys.size:
                keys = np.concatenate([g.keys, nk])
                uniq, inv = np.unique(keys, return_inverse=True)
                sums = np.concatenate([np.concatenate([g.sums, g.view_sums], axis=1), ns])
                merged = np.stack([np.bincount(inv, weights=sums[:, d], minlength=uniq.size) for d in range(6)], 1)
                g.sums, g.view_sums = merged[:, :3], merged[:, 3:]
                g.counts = np.bincount(inv, weights=np.concatenate([g.counts, nc]), minlength=uniq.size).astype(
                    np.int64
                )
                g.keys = uniq
            else:
                g.keys, g.sums, g.view_sums, g.counts = nk, ns[:, :3], ns[:, 3:], nc
        while g.keys.size > self.config.max_voxels:
            g.voxel_size *= 2.0
            g.coarsened += 1
            means = np.concatenate([g.sums, g.view_sums], axis=1) / g.counts[:, None]
            g.keys, sums, g.counts = _bin(means, g.counts, g.voxel_size, None)
            g.sums, g.view_sums = sums[:, :3], sums[:, 3:]

    def uav_ids(self) -> list[str]:
        """UAVs that have sent at least one scan, in first-seen order."""
        with self._lock:
            return list(self._grids)

    def point_count(self, uav_id: str) -> int:
        """Number of map points (occupied voxels) of ``uav_id``; 0 for an unknown UAV."""
        with self._lock:
            g = self._grids.get(uav_id)
            if g is None:
                return 0
            self._consolidate(g)
            return int(g.keys.size)

    def cloud(self, uav_id: str) -> NDArray[np.float64]:
        """``(P, 3)`` voxel centroids of ``uav_id`` in its odometry frame (empty for unknown UAVs)."""
        with self._lock:
            g = self._grids.get(uav_id)
            if g is None:
                return np.zeros((0, 3))
            self._consolidate(g)
            return g.sums / np.maximum(g.counts, 1)[:, None]

    def views(self, uav_id: str) -> NDArray[np.float64]:
        """``(P, 3)`` unit mean direction from each voxel of :meth:`cloud` back to the vehicle that saw it.

        A surface is seen from one side, so this orients its normal; a voxel seen from
        opposite sides (rare) has a short mean and gets a zero vector. Same order as
        :meth:`cloud` while no scan arrives in between (use :meth:`cloud_and_views` for
        both at once); empty for an unknown UAV.
        """
        return self.cloud_and_views(uav_id)[1]

    def cloud_and_views(self, uav_id: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`cloud` and :meth:`views` taken under one lock, so they match row for row."""
        centroids, views, _ = self._means(uav_id)
        return centroids, views

    def _means(self, uav_id: str) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Voxel centroids, unit mean views (0 where the mean vector is 0.2 or shorter: seen from
        opposite sides) and the mean vectors' lengths, under one lock, row for row."""
        with self._lock:
            g = self._grids.get(uav_id)
            if g is None:
                return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
            self._consolidate(g)
            n = np.maximum(g.counts, 1)[:, None]
            v = g.view_sums / n
            length = np.linalg.norm(v, axis=1)
            ok = length > 0.2
            return g.sums / n, np.where(ok[:, None], v / np.maximum(length, 1e-12)[:, None], 0.0), length

    def weights(self, uav_id: str) -> NDArray[np.int64]:
        """Points that fell in each voxel of :meth:`cloud` (same order)."""
        with self._lock:
            g = self._grids.get(uav_id)
            if g is None:
                return np.zeros(0, np.int64)
            self._consolidate(g)
            return g.counts.copy()

    def trajectory(self, uav_id: str) -> NDArray[np.float64]:
        """``(T, 4)`` decimated SLAM poses (x, y, z, yaw) the UAV scanned from."""
        with self._lock:
            g = self._grids.get(uav_id)
            return np.array(g.trajectory, dtype=np.float64).reshape(-1, 4) if g else np.zeros((0, 4))

    def stats(self, uav_id: str) -> UavMapStats:
        """Counters of one UAV's grid (raises KeyError for an unknown UAV)."""
        with self._lock:
            g = self._grids[uav_id]
            self._consolidate(g)
            return UavMapStats(
                uav_id, g.scans, g.duplicates, g.stale, g.points_in, int(g.keys.size), g.voxel_size, g.coarsened
            )


class DepthBuilder(MapBuilder):
    """Per-UAV voxel clouds of depth-camera points: the search's second input, never merged.

    The same voxel grid as :class:`MapBuilder` (5 cm, so the detector's DBSCAN sees the
    density it was tuned on), but each voxel sums the whole vector back to the camera
    rather than its unit direction: :meth:`cloud_views_ranges` gives, besides the view
    directions, the mean range each voxel was seen at. The detector needs it because the
    stereo depth error grows as ``0.005 z^2`` (1 cm at 1.4 m, 4.5 cm at 3 m): its structure
    tolerance for a depth point widens with the range it was seen from
    (:func:`gcs.search.detect.point_margins`).
    """

    def _toward_sensor(self, points: NDArray[np.float64], ranges: NDArray[np.float64]) -> NDArray[np.float64]:
        return -points

    def cloud_views_ranges(self, uav_id: str) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Voxel centroids, unit view directions (0 where seen from opposite sides) and mean
        ranges (m; ``nan`` where the views cancel), under one lock, row for row. Here each
        voxel sums whole vectors back to the camera, so a mean vector's length is the mean
        range it was seen at."""
        centroids, views, length = self._means(uav_id)
        return centroids, views, np.where(length > 0.2, length, np.nan)


@dataclass
class SensorClouds:
    """One mission's clouds, one builder per sensor: what a scan frame's sensor byte routes to.

    ``lidar`` is the map's input (:func:`gcs.mapping.mission.build_mission_map` merges it and
    nothing else); ``depth`` holds the depth-camera points, for the search only. The server
    (:class:`gcs.clouds.MissionClouds`) and the simulated evaluation
    (:mod:`gcs.search.evaluate`) both add scans through :meth:`add_scan`.
    """

    lidar: MapBuilder = field(default_factory=MapBuilder)
    depth: DepthBuilder = field(default_factory=DepthBuilder)

    def add_scan(
        self,
        sensor: int,
        uav_id: str,
        seq: int,
        pose: tuple[float, float, float, float],
        points: NDArray[np.floating],
        *,
        check_seq: bool = True,
    ) -> bool:
        """:meth:`MapBuilder.add_scan` on the builder of ``sensor``.

        Raises:
            ValueError: an unknown sensor, or what :meth:`MapBuilder.add_scan` raises.
        """
        if sensor == SENSOR_LIDAR:
            return self.lidar.add_scan(uav_id, seq, pose, points, check_seq=check_seq)
        if sensor == SENSOR_DEPTH:
            return self.depth.add_scan(uav_id, seq, pose, points, check_seq=check_seq)
        raise ValueError(f"unknown sensor {sensor!r}; known: {sorted(SENSORS)}")
