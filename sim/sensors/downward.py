"""Downward-looking stereo depth camera (RealSense D455-like), the altitude filter's input.

The paper's UAVs carried a second RealSense pointing down as a range finder. This model
ray-casts every pixel against the scenario boxes (walls, obstacles, platforms) and the
ground plane with the simulator's ray kernel (:func:`sim.raycast.ray_first_hit`, the
semantics of :func:`coopsar.geometry.raycast`) inside one numba kernel per frame (on the
thread pool when :func:`sim.raycast.set_parallel` is on),
then applies the stereo camera's errors:

* z-depth along the optical axis (what the RealSense SDK reports), with Gaussian noise
  growing with the square of the distance, ``sigma_z = noise_coeff * z^2`` (stereo
  disparity error is constant; the D455 datasheet's <= 2 % RMS error at 4 m gives
  ``noise_coeff = 0.005 /m``);
* holes (``nan``): below the minimum depth, beyond the maximum range, random speckle
  dropouts, occlusion shadows next to depth edges (a pixel whose neighbour along the
  95 mm stereo baseline is much nearer is seen by one imager only: the platform edge),
  occasional large texture-less / specular blobs, and rare whole-frame dropouts;
* flying-pixel outliers: a small fraction of pixels take a spurious depth anywhere in the
  valid range (wrong stereo matches), which is what the five-patch median must reject.

Camera frame (pinhole, square pixels not assumed): the optical axis is body down; image
columns increase towards body forward, rows towards body right. Pixel ``(i, j)`` has
normalised coordinates ``x = (j + 0.5 - W/2) / fx``, ``y = (i + 0.5 - H/2) / fy`` with
``fx = (W/2) / tan(hfov/2)`` and ``fy = (H/2) / tan(vfov/2)``, the convention of
:mod:`agents.altitude.patches`. The camera is rigidly mounted, so it tilts with the
airframe (pass the attitude; without it the camera is level).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.geometry import Boxes
from sim.raycast import parallel_enabled, ray_first_hit
from sim.sensors.imu import body_to_world

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


@dataclass(frozen=True)
class DownwardCameraParams:
    """Downward depth camera parameters.

    Attributes:
        width: image width, pixels. The D455 streams 848 x 480 depth; the RealSense
            decimation filter (factor 4) gives 212 x 120, the default: ~1 cm pixels on a
            floor 1-2 m below, fine enough to time a ledge crossing to a camera frame,
            and cheap enough to render in batches.
        height: image height, pixels.
        hfov_deg: horizontal (column-direction) field of view, degrees (D455 depth: 87).
        vfov_deg: vertical (row-direction) field of view, degrees (D455 depth: 58).
        min_range: nearer depths are invalid, m. The D455's minimum depth is ~0.4 m at
            reduced resolution (0.52 m at 848 x 480); the forward camera model uses 0.4.
        max_range: farther depths are invalid, m (D455 recommended range 0.6-6 m).
        noise_coeff: ``c`` in ``sigma_z = c z^2``, 1/m (<= 2 % RMS at 4 m -> 0.005).
        dropout: probability that a pixel is a random hole (speckle, low texture).
        spike_prob: probability that a pixel with a valid true depth is a flying-pixel
            outlier with a depth uniform in ``[min_range, max_range]``.
        shadow_prob: probability that an occlusion-edge pixel is a hole.
        edge_ratio: a pixel is an occlusion edge when its next pixel along the baseline
            (the next column) is nearer by more than this fraction of its depth.
        blob_prob: probability per frame of one large invalid blob (a texture-less or
            specular floor patch), covering up to ``blob_max_fraction`` of each side.
        blob_max_fraction: the largest blob side as a fraction of the image side.
        frame_drop_prob: probability per frame that the whole frame is invalid (USB drop,
            auto-exposure transient).
        mount_offset: camera position in the body frame (FLU), m.
    """

    width: int = 212
    height: int = 120
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    min_range: float = 0.4
    max_range: float = 6.0
    noise_coeff: float = 0.005
    dropout: float = 0.02
    spike_prob: float = 0.01
    shadow_prob: float = 0.7
    edge_ratio: float = 0.15
    blob_prob: float = 0.05
    blob_max_fraction: float = 0.4
    frame_drop_prob: float = 0.002
    mount_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ValueError(f"downward camera resolution must be at least 2x2, got {self.width}x{self.height}")
        if not (0.0 < self.hfov_deg < 180.0 and 0.0 < self.vfov_deg < 180.0):
            raise ValueError("downward camera field of view must be in (0, 180) degrees")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("downward camera range must satisfy 0 <= min_range < max_range")
        for name in ("dropout", "spike_prob", "shadow_prob", "blob_prob", "blob_max_fraction", "frame_drop_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DownwardCameraParams.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.noise_coeff < 0.0:
            raise ValueError(f"noise_coeff must be >= 0, got {self.noise_coeff}")

    def normalised_coords(self) -> tuple[F64, F64]:
        """Normalised image coordinates of pixel centres: ``x`` per column ``(W,)``, ``y`` per row ``(H,)``."""
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        fy = (self.height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)
        x = (np.arange(self.width) + 0.5 - self.width / 2.0) / fx
        y = (np.arange(self.height) + 0.5 - self.height / 2.0) / fy
        return x, y


class DownwardCamera:
    """Renders downward depth images for a batch of vehicles.

    Args:
        params: camera parameters (D455-like defaults).
    """

    def __init__(self, params: DownwardCameraParams | None = None) -> None:
        self.params = params or DownwardCameraParams()
        x, y = self.params.normalised_coords()
        yy, xx = np.meshgrid(y, x, indexing="ij")
        norm = np.sqrt(xx * xx + yy * yy + 1.0)
        # Body FLU direction of each pixel: forward x, right = -left y, down = -up.
        d = np.stack([xx, -yy, -np.ones_like(xx)], axis=-1) / norm[..., None]
        self.dirs_body: F64 = np.ascontiguousarray(d.reshape(-1, 3))
        self.depth_per_range: F64 = (1.0 / norm).reshape(-1)

    def render(
        self,
        positions: ArrayLike,
        yaws: ArrayLike,
        boxes: Boxes,
        rng: np.random.Generator | None,
        attitude: ArrayLike | None = None,
        ground_z: float = 0.0,
    ) -> F32:
        """Depth images ``(N, H, W)`` float32 in metres, ``nan`` where invalid.

        Args:
            positions: ``(N, 3)`` vehicle positions (world, m).
            yaws: ``(N,)`` yaws, rad.
            boxes: the scenario geometry (``Boxes.from_scenario``).
            rng: random source for the noise; ``None`` renders the exact, noise-free depth
                (still ``nan`` outside ``[min_range, max_range]``).
            attitude: optional ``(N, 2)`` roll, pitch or ``(N, 3)`` roll, pitch, yaw (the
                yaw column is ignored in favour of ``yaws``); ``None``: level camera.
            ground_z: height of the ground plane, m (``scenario.arena.min[2]``).
        """
        p = self.params
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"positions must be (N, 3), got shape {pos.shape}")
        n = pos.shape[0]
        yaw = np.broadcast_to(np.asarray(yaws, dtype=np.float64).reshape(-1), (n,))
        att = np.zeros((n, 3))
        if attitude is not None:
            a = np.asarray(attitude, dtype=np.float64)
            if a.ndim != 2 or a.shape[0] != n or a.shape[1] not in (2, 3):
                raise ValueError(f"attitude must be (N, 2) or (N, 3) with N={n}, got shape {a.shape}")
            att[:, :2] = a[:, :2]
        att[:, 2] = yaw
        rot = np.ascontiguousarray(body_to_world(att))
        origin = np.ascontiguousarray(pos + rot @ np.asarray(p.mount_offset, dtype=np.float64))
        noisy = rng is not None
        shape = (n, p.height, p.width)
        if noisy:
            gauss = rng.standard_normal(shape, dtype=np.float32)
            roll = rng.random(shape, dtype=np.float32)
            roll2 = rng.random(shape, dtype=np.float32)
        else:
            gauss = roll = roll2 = np.zeros((1, 1, 1), dtype=np.float32)
        out = np.empty(shape, dtype=np.float32)
        parallel = parallel_enabled() and n >= PARALLEL_MIN_VEHICLES
        kernel = _render_parallel if parallel else _render_serial
        kernel(
            origin,
            rot,
            self.dirs_body,
            self.depth_per_range,
            np.ascontiguousarray(boxes.lo, dtype=np.float64).reshape(-1, 3),
            np.ascontiguousarray(boxes.hi, dtype=np.float64).reshape(-1, 3),
            self._candidates(origin, rot, boxes, float(ground_z)),
            float(ground_z),
            noisy,
            gauss,
            roll,
            roll2,
            p.noise_coeff,
            p.dropout,
            p.spike_prob,
            p.shadow_prob,
            p.edge_ratio,
            p.min_range,
            p.max_range,
            out,
        )
        if noisy:
            self._frame_holes(out, rng)
        return out

    def _candidates(self, origin: F64, rot: F64, boxes: Boxes, ground_z: float) -> NDArray[np.bool_]:
        """``(N, B)``: boxes each camera can see (a conservative cull that keeps results exact).

        A box can be hit only if its bottom is below the camera (all rays point down while
        the tilt stays under the half field of view) and its footprint overlaps the
        bounding rectangle of the view frustum cut at the lowest surface (the ground).
        """
        lo, hi = boxes.lo, boxes.hi
        if len(boxes) == 0:
            return np.zeros((origin.shape[0], 0), dtype=bool)
        corners = self.dirs_body[[0, self.params.width - 1, -self.params.width, -1]]
        d = np.einsum("nij,kj->nki", rot, corners)
        down = np.minimum(d[..., 2], -1e-6)
        drop = np.maximum(origin[:, 2] - min(float(lo[:, 2].min()), ground_z), 0.0) + 1e-6
        reach = d[..., :2] * (drop[:, None] / -down)[..., None]
        fx_lo = origin[:, None, :2] + np.minimum(reach.min(axis=1), 0.0)[:, None, :]
        fx_hi = origin[:, None, :2] + np.maximum(reach.max(axis=1), 0.0)[:, None, :]
        steep = np.all(d[..., 2] < 0.0, axis=1)
        overlap = np.all((lo[None, :, :2] <= fx_hi) & (hi[None, :, :2] >= fx_lo), axis=-1)
        below = lo[None, :, 2] < origin[:, None, 2]
        return np.ascontiguousarray(np.where(steep[:, None], overlap & below, True))

    def _frame_holes(self, out: F32, rng: np.random.Generator) -> None:
        """Blank the large blobs and the dropped frames of a batch in place."""
        p = self.params
        n, h, w = out.shape
        if p.blob_prob > 0.0:
            for i in np.flatnonzero(rng.random(n) < p.blob_prob):
                bh = max(1, int(rng.uniform(0.1, p.blob_max_fraction) * h))
                bw = max(1, int(rng.uniform(0.1, p.blob_max_fraction) * w))
                r0, c0 = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
                out[i, r0 : r0 + bh, c0 : c0 + bw] = np.nan
        if p.frame_drop_prob > 0.0:
            out[rng.random(n) < p.frame_drop_prob] = np.nan


def _render_impl(
    origin: F64,
    rot: F64,
    dirs: F64,
    depth_per_range: F64,
    lo: F64,
    hi: F64,
    cand: NDArray[np.bool_],
    ground_z: float,
    noisy: bool,
    gauss: F32,
    roll: F32,
    roll2: F32,
    c: float,
    dropout: float,
    spike: float,
    shadow: float,
    edge: float,
    zmin: float,
    zmax: float,
    out: F32,
) -> None:
    """Ray-cast, noise and per-pixel holes for every vehicle ``i`` of the batch."""
    h, w = out.shape[1], out.shape[2]
    k_all = dirs.shape[0]
    for i in nb.prange(origin.shape[0]):
        exact = np.empty(k_all)
        sel = np.flatnonzero(cand[i])
        blo = lo[sel]
        bhi = hi[sel]
        ox, oy, oz = origin[i, 0], origin[i, 1], origin[i, 2]
        for k in range(k_all):
            bx, by, bz = dirs[k, 0], dirs[k, 1], dirs[k, 2]
            dx = rot[i, 0, 0] * bx + rot[i, 0, 1] * by + rot[i, 0, 2] * bz
            dy = rot[i, 1, 0] * bx + rot[i, 1, 1] * by + rot[i, 1, 2] * bz
            dz = rot[i, 2, 0] * bx + rot[i, 2, 1] * by + rot[i, 2, 2] * bz
            exact[k] = ray_first_hit(ox, oy, oz, dx, dy, dz, blo, bhi, ground_z, np.inf) * depth_per_range[k]
        for v in range(h):
            for u in range(w):
                k = v * w + u
                z = exact[k]
                if not math.isfinite(z):
                    out[i, v, u] = np.nan
                    continue
                if noisy:
                    z += c * z * z * gauss[i, v, u]
                    r = roll[i, v, u]
                    if r < dropout:
                        out[i, v, u] = np.nan
                        continue
                    if r < dropout + spike and zmin <= exact[k] <= zmax:
                        z = zmin + (zmax - zmin) * roll2[i, v, u]
                    if u + 1 < w and exact[k + 1] < exact[k] * (1.0 - edge) and roll2[i, v, u] < shadow:
                        out[i, v, u] = np.nan
                        continue
                out[i, v, u] = z if zmin <= z <= zmax else np.nan


_render_serial = nb.njit(cache=True)(_render_impl)
_render_parallel = nb.njit(cache=True, parallel=True)(_render_impl)

#: With the simulator's parallel switch on (:func:`sim.raycast.set_parallel`), batches of at
#: least this many vehicles render on numba's pool (a hand-off costs more than one image).
PARALLEL_MIN_VEHICLES = 4
