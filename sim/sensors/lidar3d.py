"""3-D LiDAR, Velodyne VLP-16-like: 16 lines over +-15 degrees, body-frame point cloud.

VLP-16 datasheet figures: 16 channels at 2-degree spacing from -15 to +15 degrees, 360
degrees horizontally at 0.1-0.4 degree resolution (5-20 Hz), range up to 100 m, accuracy
+-3 cm. The cloud is in the body frame (FLU) at the sensor, for mapping; the ground and
platform tops are seen like any surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.noise import NORMAL_MASK, NORMAL_TABLE, hash3
from sim.raycast import cast_body_rays
from sim.scene import SimScene

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Lidar3DParams:
    """3-D LiDAR parameters.

    Attributes:
        channels: number of lines (16).
        vfov_deg: lines span ``+-vfov_deg`` (15).
        h_resolution_deg: horizontal step, degrees (0.4 = VLP-16 at 20 Hz; 0.2 at 10 Hz).
        min_range: m (VLP-16 blind zone ~0.5 m is typical in practice).
        max_range: m (100).
        noise_std: range noise, m (accuracy +-3 cm, taken as 1.5 cm one-sigma).
        up_offset: sensor height above the vehicle centre, m.
    """

    channels: int = 16
    vfov_deg: float = 15.0
    h_resolution_deg: float = 0.4
    min_range: float = 0.5
    max_range: float = 100.0
    noise_std: float = 0.015
    up_offset: float = 0.1

    def __post_init__(self) -> None:
        if self.channels < 1:
            raise ValueError("channels must be >= 1")
        if not 0.0 < self.h_resolution_deg <= 90.0:
            raise ValueError("h_resolution_deg must be in (0, 90]")

    @property
    def columns(self) -> int:
        return round(360.0 / self.h_resolution_deg)

    def ray_directions(self) -> F64:
        """Unit body-frame directions ``(channels * columns, 3)``, line-major."""
        el = np.radians(np.linspace(-self.vfov_deg, self.vfov_deg, self.channels))
        az = np.arange(self.columns) * (2.0 * np.pi / self.columns)
        e, a = np.meshgrid(el, az, indexing="ij")
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
        return np.ascontiguousarray(d.reshape(-1, 3))


@nb.njit(cache=True)
def _noise(
    ranges: F64, keys: NDArray[np.uint64], counters: NDArray[np.uint64], std: float, lo: float, hi: float, table: F64
):
    for i in range(ranges.shape[0]):
        for j in range(ranges.shape[1]):
            r = ranges[i, j]
            if std > 0.0 and np.isfinite(r):
                r += std * table[hash3(keys[i], counters[i], np.uint64(j)) & NORMAL_MASK]
            ranges[i, j] = r if lo <= r <= hi else np.inf


class Lidar3D:
    """A VLP-16-like scanner for a batch of vehicles."""

    def __init__(self, scene: SimScene, params: Lidar3DParams | None = None) -> None:
        self.scene = scene
        self.params = params or Lidar3DParams()
        self.dirs = self.params.ray_directions()

    def ranges(
        self, pos: ArrayLike, yaw: ArrayLike, keys: ArrayLike | None = None, counters: ArrayLike | None = None
    ) -> F64:
        """Range image ``(V, channels, columns)``, metres (``inf``: no return)."""
        p = self.params
        pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3) + np.array([0.0, 0.0, p.up_offset])
        s = self.scene
        r = cast_body_rays(pos, yaw, self.dirs, s.lo, s.hi, np.inf, s.ground_z, single=True)
        n = pos.shape[0]
        k = np.zeros(n, np.uint64) if keys is None else np.ascontiguousarray(keys, dtype=np.uint64)
        c = np.zeros(n, np.uint64) if counters is None else np.ascontiguousarray(counters, dtype=np.uint64)
        _noise(r, k, c, p.noise_std if keys is not None else 0.0, p.min_range, p.max_range, NORMAL_TABLE)
        return r.reshape(n, p.channels, p.columns)

    def point_cloud(self, pos: ArrayLike, yaw: float, key: int | None = None, counter: int = 0) -> F32:
        """Body-frame (FLU, at the sensor) points ``(M, 3)`` float32 of one vehicle's valid returns."""
        keys = None if key is None else [key]
        r = self.ranges(np.asarray(pos).reshape(1, 3), [yaw], keys, [counter]).reshape(-1)
        ok = np.isfinite(r)
        return (self.dirs[ok] * r[ok, None]).astype(np.float32)
