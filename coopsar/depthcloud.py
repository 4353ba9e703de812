"""Forward depth-camera points for the ground station's search: back-projection and thinning.

The 3-D LiDAR (VLP-16) has a blind cone under it: its lowest beam is 15 degrees down, so
from the 1 m flight height a 0.3 m box top nearer than 2.6 m is never hit. The forward
depth camera (RealSense D455-like, 87 x 58 degrees, its lower edge 29 degrees down) covers
that cone, so each UAV also sends depth-camera points, marked
:data:`coopsar.protocol.SENSOR_DEPTH` on the drone link: the search uses them, the map
merge does not (it stays LiDAR-only).

One function, :func:`depth_points`, is what the onboard agent sends
(``agents.loop.reports``) and what the simulated evaluation flight sends
(``gcs.mapping.simulate.fly(depth=...)``), so the evaluation measures the live system.

* **Back-projection**: a pixel ``(row, col)`` of an ``H x W`` image of z-depths ``z``
  (along the optical axis, as the RealSense SDK gives it) is the body-frame (FLU) point
  ``z * (1, -u / fx, -v / fy)`` with ``u = col + 0.5 - W / 2``, ``v = row + 0.5 - H / 2``
  and ``fx = (W / 2) / tan(hfov / 2)`` (``fy`` likewise): the pinhole model of
  :meth:`sim.sensors.depth.DepthCameraParams.ray_directions`, plus the camera's mount
  offset in the body frame (0 on the SITL airframe).
* **Range**: only pixels with ``z <= max_depth`` (3 m by default). The D455's error grows
  as ``0.005 z^2`` (4.5 cm at 3 m, 8 cm at 4 m); the LiDAR sees everything farther than
  the blind cone's 2.6 m anyway, so the camera's worse far range adds nothing but noise.
* **Thinning**: the image is cut into ``block x block`` pixel blocks (``block`` chosen so at
  most ``max_grid`` blocks remain: 48 x 64, the SITL's own image, kept whole; a full D455
  848 x 480 image would be cut into 14 x 14 pixel blocks) and each block keeps its *median* pixel, back-projected
  along that pixel's own ray: a real measurement, never a blend of the two sides of a depth
  edge (a block mean would put "flying pixels" in the gap between a box and the wall behind
  it, exactly where the search looks for objects), and less noisy than one pixel.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class DepthPointsConfig:
    """What the depth stream sends.

    Attributes:
        hfov_deg, vfov_deg: the camera's field of view (D455 depth: 87 x 58 degrees).
        max_depth: pixels deeper than this (z along the optical axis, m) are not sent.
        max_grid: at most this many (rows, columns) blocks are kept per image.
        offset: the camera's position in the body frame (FLU), m.
        rate_hz: frames per second (vehicle time): 2 Hz, the LiDAR's rate. At the 0.6 m/s
            cruise that is a frame every 0.3 m, well inside the 1.3-3 m band each frame
            covers under the LiDAR's blind cone, so every surface there is seen from several
            places; faster would only repeat voxels the map already holds. A frame is at most
            48 x 64 points (37 KB), less than a LiDAR sweep (4 000 points, 48 KB).
    """

    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    max_depth: float = 3.0
    max_grid: tuple[int, int] = (48, 64)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = 2.0

    def __post_init__(self) -> None:
        if not (0.0 < self.hfov_deg < 180.0 and 0.0 < self.vfov_deg < 180.0):
            raise ValueError("the field of view must be in (0, 180) degrees")
        if not self.max_depth > 0.0:
            raise ValueError(f"max_depth must be > 0, got {self.max_depth}")
        if min(self.max_grid) < 1:
            raise ValueError(f"max_grid must be positive, got {self.max_grid}")
        if self.rate_hz < 0.0:
            raise ValueError(f"rate_hz must be >= 0 (0: off), got {self.rate_hz}")


def block_size(shape: tuple[int, int], max_grid: tuple[int, int]) -> int:
    """The smallest square block that leaves at most ``max_grid`` blocks of an image of ``shape``."""
    return max(1, math.ceil(shape[0] / max_grid[0]), math.ceil(shape[1] / max_grid[1]))


def depth_points(depth_m: ArrayLike, config: DepthPointsConfig | None = None) -> F32:
    """Body-frame (FLU) points of a forward depth image, thinned to one per block.

    Args:
        depth_m: ``(H, W)`` z-depths along the optical axis, metres (``nan`` invalid, ``inf``
            nothing in range), the camera level with the body (as the SITL renders it).
        config: field of view, range, thinning, mount offset.

    Returns:
        ``(K, 3)`` float32 points, at most one per block, row-major block order.

    Raises:
        ValueError: ``depth_m`` is not an image.
    """
    cfg = config or DepthPointsConfig()
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2 or min(d.shape) < 1:
        raise ValueError(f"depth_m must be an (H, W) image, got shape {d.shape}")
    h, w = d.shape
    valid = np.isfinite(d) & (d > 0.0) & (d <= cfg.max_depth)
    b = block_size((h, w), cfg.max_grid)
    if b == 1:
        rows, cols = np.nonzero(valid)
    else:
        hb, wb = h // b, w // b
        blocks = np.where(valid, d, np.nan)[: hb * b, : wb * b].reshape(hb, b, wb, b).transpose(0, 2, 1, 3)
        blocks = blocks.reshape(hb, wb, b * b)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-invalid block has no median
            med = np.nanmedian(blocks, axis=-1)
        off = np.abs(blocks - med[..., None])
        pick = np.argmin(np.where(np.isnan(off), np.inf, off), axis=-1)
        br, bc = np.nonzero(np.isfinite(med))
        k = pick[br, bc]
        rows, cols = br * b + k // b, bc * b + k % b
    z = d[rows, cols]
    fx = (w / 2.0) / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    fy = (h / 2.0) / math.tan(math.radians(cfg.vfov_deg) / 2.0)
    u = cols + 0.5 - w / 2.0
    v = rows + 0.5 - h / 2.0
    pts = np.stack([z, -u / fx * z, -v / fy * z], axis=1) + np.asarray(cfg.offset, dtype=np.float64)
    return pts.astype(np.float32)
