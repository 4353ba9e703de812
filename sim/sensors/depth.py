"""Forward stereo depth camera, RealSense D455-like.

Pinhole model with the D455 depth field of view (87 x 58 degrees) at any resolution (small
for training). A pixel reports z-depth along the optical axis, as the RealSense SDK does.
Errors follow the D455 datasheet and stereo geometry:

* depth noise grows with the square of distance (stereo disparity error is constant, so
  ``sigma_z = c z^2``); the datasheet's RMS error of <= 2 % at 4 m gives ``c = 0.005 /m``;
* below the minimum depth (0.4 m, D455 at reduced resolution) the matcher fails: invalid;
* beyond ``max_range`` nothing is reported: ``inf`` (the policy reads it as far);
* holes: occlusion shadows at depth edges (a background pixel immediately left of a nearer
  surface is seen by only one imager of the 95 mm baseline) and random speckle dropouts.

Invalid pixels are ``nan`` (``coopsar.guidance_io.normalise_depth`` maps them to 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.guidance_io import DEPTH_MAX
from sim.noise import NORMAL_MASK, NORMAL_TABLE, hash3, hash_uniform_a, hash_uniform_b
from sim.raycast import bounding_planes, cast_body_rays
from sim.scene import SimScene

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class DepthCameraParams:
    """Forward depth camera parameters.

    Attributes:
        width: image width, pixels.
        height: image height, pixels.
        hfov_deg: horizontal field of view (D455 depth: 87 deg).
        vfov_deg: vertical field of view (D455 depth: 58 deg).
        min_range: minimum valid depth, m (0.4).
        max_range: maximum reported depth, m (6 m: the usable indoor range the policy sees).
        noise_coeff: ``c`` in ``sigma_z = c z^2``, 1/m (2 % RMS at 4 m -> 0.005).
        dropout: probability a pixel is a random hole (speckle, texture-less patches).
        shadow_prob: probability an occlusion-edge pixel is a hole.
        edge_ratio: a pixel is an occlusion edge when its right neighbour is nearer by more
            than this fraction of its depth.
        forward_offset: camera position ahead of the vehicle centre, m.
        up_offset: camera position above the vehicle centre, m.
    """

    width: int = 32
    height: int = 24
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    min_range: float = 0.4
    max_range: float = 6.0
    noise_coeff: float = 0.005
    dropout: float = 0.01
    shadow_prob: float = 0.7
    edge_ratio: float = 0.15
    forward_offset: float = 0.0
    up_offset: float = 0.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"depth resolution must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.hfov_deg < 180.0 or not 0.0 < self.vfov_deg < 180.0:
            raise ValueError("depth field of view must be in (0, 180) degrees")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("depth range must satisfy 0 <= min_range < max_range")
        if not (0.0 <= self.dropout <= 1.0 and 0.0 <= self.shadow_prob <= 1.0):
            raise ValueError("dropout and shadow_prob are probabilities in [0, 1]")

    def ray_directions(self) -> tuple[F64, F64]:
        """Unit body-frame (FLU) directions of the pixels, row-major ``(H*W, 3)``, and each
        direction's forward component (z-depth = range * forward)."""
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        fy = (self.height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)
        u = np.arange(self.width) + 0.5 - self.width / 2.0
        v = np.arange(self.height) + 0.5 - self.height / 2.0
        vv, uu = np.meshgrid(v, u, indexing="ij")
        d = np.stack([np.ones_like(uu), -uu / fx, -vv / fy], axis=-1).reshape(-1, 3)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.ascontiguousarray(d), np.ascontiguousarray(d[:, 0])


@nb.njit(cache=True)
def _post_one(
    ranges: F64,
    fwd: F64,
    h: int,
    w: int,
    key: np.uint64,
    ctr: np.uint64,
    min_r: float,
    max_r: float,
    c: float,
    dropout: float,
    shadow: float,
    edge: float,
    noisy: bool,
    table: F64,
    normalise: bool,
    depth_max: float,
    out: F32,
) -> None:
    """Ranges -> z-depth with noise and holes; metres, or (``normalise``) exactly
    ``guidance_io.normalise_depth`` of the float32 metres."""
    for v in range(h):
        for u in range(w):
            k = v * w + u
            z = ranges[k] * fwd[k]
            if math.isfinite(z):
                if noisy:
                    hs = hash3(key, ctr, np.uint64(k))
                    z += c * z * z * table[hs & NORMAL_MASK]
                    if hash_uniform_a(hs) < dropout:
                        z = np.nan
                    elif u + 1 < w:
                        zr = ranges[k + 1] * fwd[k + 1]
                        if zr < z * (1.0 - edge) and hash_uniform_b(hs) < shadow:
                            z = np.nan
                if z < min_r:
                    z = np.nan
                elif z > max_r:
                    z = np.inf
            else:
                z = np.inf
            zf = np.float32(z)
            if normalise:
                zf = np.float32(0.0) if math.isnan(z) else np.float32(min(max(float(zf) / depth_max, 0.0), 1.0))
            out[v, u] = zf


@nb.njit(cache=True)
def _post(
    ranges: F64,
    fwd: F64,
    h: int,
    w: int,
    keys: NDArray[np.uint64],
    counters: NDArray[np.uint64],
    min_r: float,
    max_r: float,
    c: float,
    dropout: float,
    shadow: float,
    edge: float,
    noisy: bool,
    table: F64,
    normalise: bool,
    depth_max: float,
    out: F32,
) -> None:
    for i in range(ranges.shape[0]):
        _post_one(
            ranges[i],
            fwd,
            h,
            w,
            keys[i],
            counters[i],
            min_r,
            max_r,
            c,
            dropout,
            shadow,
            edge,
            noisy,
            table,
            normalise,
            depth_max,
            out[i],
        )


class DepthCamera:
    """A forward depth camera rendered for a batch of vehicles.

    Args:
        scene: geometry to render.
        params: camera parameters.
    """

    def __init__(self, scene: SimScene, params: DepthCameraParams | None = None) -> None:
        self.scene = scene
        self.params = params or DepthCameraParams()
        self.dirs, self.forward = self.params.ray_directions()
        self.planes = bounding_planes(self.dirs)
        # a box farther than this can only give depths beyond max_range (reported as inf)
        self.cull_range = self.params.max_range / float(self.forward.min())
        self._ranges: F64 | None = None

    def render(
        self,
        pos: ArrayLike,
        yaw: ArrayLike,
        keys: ArrayLike | None = None,
        counters: ArrayLike | None = None,
        out: F32 | None = None,
        normalised: bool = False,
    ) -> F32:
        """Depth images ``(V, H, W)`` float32 metres (``nan`` invalid, ``inf`` nothing in range).

        Args:
            pos: ``(V, 3)`` vehicle positions; yaw: ``(V,)`` yaws.
            keys: ``(V,)`` uint64 noise keys (one stream per vehicle); ``None``: noise-free.
            counters: ``(V,)`` uint64 frame counters (a new draw each frame).
            out: optional output buffer.
            normalised: return the policy input instead, bit-identical to
                ``coopsar.guidance_io.normalise_depth`` of the metric image (one pass, no
                intermediate image).
        """
        p = self.params
        pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
        yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
        origin = pos
        if p.forward_offset or p.up_offset:
            origin = pos + np.stack(
                [p.forward_offset * np.cos(yaw), p.forward_offset * np.sin(yaw), np.full_like(yaw, p.up_offset)], -1
            )
        n = pos.shape[0]
        if self._ranges is None or self._ranges.shape[0] != n:
            self._ranges = np.empty((n, self.dirs.shape[0]))
        s = self.scene
        cast_body_rays(
            origin, yaw, self.dirs, s.lo, s.hi, np.inf, s.ground_z, self._ranges, self.planes, self.cull_range, True
        )
        if out is None:
            out = np.empty((n, p.height, p.width), dtype=np.float32)
        noisy = keys is not None
        k = np.zeros(n, np.uint64) if keys is None else np.ascontiguousarray(keys, dtype=np.uint64)
        c = np.zeros(n, np.uint64) if counters is None else np.ascontiguousarray(counters, dtype=np.uint64)
        _post(
            self._ranges,
            self.forward,
            p.height,
            p.width,
            k,
            c,
            p.min_range,
            p.max_range,
            p.noise_coeff,
            p.dropout,
            p.shadow_prob,
            p.edge_ratio,
            noisy,
            NORMAL_TABLE,
            normalised,
            DEPTH_MAX,
            out,
        )
        return out
