"""Planar 360-degree LiDAR reduced to the paper's 72 sectors.

A horizontal scanner (RPLIDAR A3/S2-class: 0.15-25 m, ~1 cm range noise at indoor
distances) fires ``rays_per_sector`` beams in each 5-degree sector. Sector ``s`` spans
bearings ``5 s +- 2.5`` degrees CCW from forward, exactly the bucketing of
:func:`coopsar.guidance_io.sectorise`, and reports the minimum valid range (``inf`` when
no beam returned). The scan plane is level (a stabilised mount; the small tilt of a
velocity-controlled quadrotor at <= 3 m/s^2 is under 18 degrees only at full acceleration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.guidance_io import SCAN_SECTORS
from sim.noise import NORMAL_MASK, NORMAL_TABLE, hash3
from sim.raycast import bounding_planes, cast_body_rays
from sim.scene import SimScene

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class PlanarScanParams:
    """Planar LiDAR parameters.

    Attributes:
        rays_per_sector: beams per 5-degree sector (2 -> 2.5 deg resolution, 144 beams).
        min_range: returns nearer than this are dropped, m (RPLIDAR: 0.15).
        max_range: returns beyond this are dropped, m (RPLIDAR A3 indoors: 25).
        noise_std: range noise, m (~1 cm at indoor ranges).
        up_offset: scanner height above the vehicle centre, m.
    """

    rays_per_sector: int = 2
    min_range: float = 0.15
    max_range: float = 25.0
    noise_std: float = 0.01
    up_offset: float = 0.0

    def __post_init__(self) -> None:
        if self.rays_per_sector < 1:
            raise ValueError(f"rays_per_sector must be >= 1, got {self.rays_per_sector}")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("scan range must satisfy 0 <= min_range < max_range")

    def bearings(self) -> F64:
        """Body-frame bearing of every beam, radians CCW from forward, sector by sector."""
        width = 2.0 * math.pi / SCAN_SECTORS
        k = self.rays_per_sector
        offsets = ((np.arange(k) + 0.5) / k - 0.5) * width
        return (np.arange(SCAN_SECTORS)[:, None] * width + offsets[None, :]).reshape(-1)


@nb.njit(cache=True)
def _sectorise(
    ranges: F64,
    k: int,
    keys: NDArray[np.uint64],
    counters: NDArray[np.uint64],
    noise: float,
    min_r: float,
    max_r: float,
    table: F64,
    raw: F64,
    out: F64,
) -> None:
    for i in range(ranges.shape[0]):
        for s in range(out.shape[1]):
            best = np.inf
            for j in range(k):
                b = s * k + j
                r = ranges[i, b]
                if math.isfinite(r) and noise > 0.0:
                    r += noise * table[hash3(keys[i], counters[i], np.uint64(b)) & NORMAL_MASK]
                if not (min_r <= r <= max_r):
                    r = np.inf
                raw[i, b] = r
                if r < best:
                    best = r
            out[i, s] = best


class PlanarScanner:
    """The 72-sector planar scan for a batch of vehicles."""

    def __init__(self, scene: SimScene, params: PlanarScanParams | None = None) -> None:
        self.scene = scene
        self.params = params or PlanarScanParams()
        b = self.params.bearings()
        self.beam_bearings = b
        self.dirs = np.ascontiguousarray(np.stack([np.cos(b), np.sin(b), np.zeros_like(b)], axis=-1))
        self.planes = bounding_planes(self.dirs)
        self.raw: F64 = np.empty((0, b.size))
        self._ranges: F64 = np.empty((0, b.size))

    def scan(
        self,
        pos: ArrayLike,
        yaw: ArrayLike,
        keys: ArrayLike | None = None,
        counters: ArrayLike | None = None,
        out: F64 | None = None,
    ) -> F64:
        """Sector minima ``(V, 72)`` in metres (``inf``: no return); beams kept in ``self.raw``.

        Args:
            pos: ``(V, 3)`` positions; yaw: ``(V,)`` yaws.
            keys, counters: ``(V,)`` uint64 noise streams; ``keys=None``: noise-free.
            out: optional ``(V, 72)`` float64 buffer.
        """
        p = self.params
        pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
        if p.up_offset:
            pos = pos + np.array([0.0, 0.0, p.up_offset])
        n = pos.shape[0]
        if self._ranges.shape[0] != n:
            self._ranges = np.empty((n, self.dirs.shape[0]))
            self.raw = np.empty((n, self.dirs.shape[0]))
        s = self.scene
        cast_body_rays(
            pos, yaw, self.dirs, s.lo, s.hi, np.inf, s.ground_z, self._ranges, self.planes, p.max_range + 0.1, True
        )
        if out is None:
            out = np.empty((n, SCAN_SECTORS))
        noise = p.noise_std if keys is not None else 0.0
        k = np.zeros(n, np.uint64) if keys is None else np.ascontiguousarray(keys, dtype=np.uint64)
        c = np.zeros(n, np.uint64) if counters is None else np.ascontiguousarray(counters, dtype=np.uint64)
        _sectorise(self._ranges, p.rays_per_sector, k, c, noise, p.min_range, p.max_range, NORMAL_TABLE, self.raw, out)
        return out
