"""LiDAR-SLAM odometry: accurate in x, y and yaw, drifting in z in feature-poor corridors.

The paper's UAVs localised with lidarslam_ros2 on a 3-D LiDAR. Indoors that solution held
x, y and heading well, but its height "failed to maintain an accurate z position soon
after take-off and did not regain reliable positioning": scan matching constrains z only
through floor, ceiling and horizontal edges, and a 16-channel sensor (Velodyne VLP-16:
+-15 deg vertical field of view in 2 deg steps) in a narrow corridor sees mostly two
parallel, featureless walls. This model reproduces that behaviour:

* x, y and yaw errors are first-order Gauss-Markov processes (correlated, not white: a
  scan-matching error persists for a few scans) with centimetre and sub-degree spreads;
* the z error is a random walk everywhere, plus, scaled by how feature-poor the
  surroundings are, a faster random walk, a steady slide in a per-run direction (the
  degenerate direction of a corridor scan match) and occasional jumps (a wrong scan
  match snapping to a shifted local map); it never recovers by itself, as in the paper.

Feature-poorness comes from the geometry around the UAV (:func:`feature_poorness`): a
level 360-degree ring of LiDAR rays is cast against the scenario boxes, surface normals
are estimated from neighbouring returns as a scan matcher would, and the poorness is
``1 - 2 lambda_min`` of the returns' normal information matrix ``mean(n n^T)`` (0 in a
room with walls on all sides, near 1 in a long corridor or in the open).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.geometry import Boxes
from sim.raycast import ray_first_hit

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SlamOdometryParams:
    """Error model of LiDAR-SLAM odometry (lidarslam_ros2-class on a VLP-16-class LiDAR).

    Attributes:
        xy_std: steady-state standard deviation of the x and y errors, m. Scan-to-map
            matching averages thousands of returns of +-3 cm range accuracy (VLP-16
            datasheet) into ~1 cm repeatable positions indoors: 0.01.
        xy_tau: correlation time of the x, y errors, s (a few scans at 10 Hz: 2).
        yaw_std: steady-state standard deviation of the yaw error, rad (0.1 deg: walls
            metres away constrain the heading to ~1 mrad).
        yaw_tau: correlation time of the yaw error, s.
        z_noise_std: white jitter of each z output, m (5 mm).
        z_walk: random-walk intensity of the z error everywhere, m/sqrt(s)
            (feature-rich rooms: ~1 cm after 10 s).
        z_walk_poor: extra random-walk intensity at full feature-poorness, m/sqrt(s)
            (~6 cm after 10 s in a corridor).
        z_slide_min: smallest steady z slide at full feature-poorness, m/s.
        z_slide_max: largest steady z slide at full feature-poorness, m/s. Each run draws
            a slide speed uniformly in ``[z_slide_min, z_slide_max]`` with a random sign;
            with a corridor traversal of ~20-40 s this gives the decimetre-scale offsets
            the paper's Fig. 9 shows within the first minute.
        jump_rate: rate of scan-match jumps at full feature-poorness, 1/s.
        jump_std: standard deviation of a jump, m.
        poor_threshold: feature-poorness below which the corridor terms are off; above
            it they scale linearly to full at poorness 1. The sapience rooms score
            0.1-0.6, its corridor 0.7-0.9.
        scan_rays: rays of the level ring used by :func:`feature_poorness` (VLP-16
            horizontal ring subsampled to 5 deg).
        scan_max_range: LiDAR range, m (VLP-16: 100 m); farther surfaces give no return.
    """

    xy_std: float = 0.01
    xy_tau: float = 2.0
    yaw_std: float = math.radians(0.1)
    yaw_tau: float = 2.0
    z_noise_std: float = 0.005
    z_walk: float = 0.003
    z_walk_poor: float = 0.02
    z_slide_min: float = 0.02
    z_slide_max: float = 0.04
    jump_rate: float = 0.05
    jump_std: float = 0.05
    poor_threshold: float = 0.55
    scan_rays: int = 72
    scan_max_range: float = 100.0

    def __post_init__(self) -> None:
        for name in (
            "xy_std",
            "yaw_std",
            "z_noise_std",
            "z_walk",
            "z_walk_poor",
            "z_slide_min",
            "jump_rate",
            "jump_std",
        ):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"SlamOdometryParams.{name} must be >= 0, got {getattr(self, name)}")
        if not (self.xy_tau > 0.0 and self.yaw_tau > 0.0):
            raise ValueError("SlamOdometryParams.xy_tau and yaw_tau must be > 0")
        if self.z_slide_max < self.z_slide_min:
            raise ValueError("SlamOdometryParams.z_slide_max must be >= z_slide_min")
        if not 0.0 <= self.poor_threshold < 1.0:
            raise ValueError(f"SlamOdometryParams.poor_threshold must be in [0, 1), got {self.poor_threshold}")
        if self.scan_rays < 8:
            raise ValueError(f"SlamOdometryParams.scan_rays must be >= 8, got {self.scan_rays}")


class SlamEstimate(NamedTuple):
    """One batched odometry output.

    Attributes:
        pos: ``(N, 3)`` estimated position, m, world frame.
        yaw: ``(N,)`` estimated yaw, rad, in ``[-pi, pi)``.
    """

    pos: F64
    yaw: F64


def ring_directions(n_rays: int) -> F64:
    """Unit directions ``(R, 3)`` of a level ring of ``n_rays`` rays, CCW from world +x."""
    a = np.arange(n_rays) * (2.0 * math.pi / n_rays)
    return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)


def feature_poorness_from_scan(ranges: ArrayLike, bearings: ArrayLike) -> F64:
    """Feature-poorness ``(N,)`` in ``[0, 1]`` of full-circle planar scans.

    Surface normals are estimated from the two neighbours of each return (the scan is
    treated as circular); returns at a depth discontinuity (neighbours' ranges differ by
    more than half the return's range) or next to a miss carry no normal. The information
    matrix ``M = mean over all rays of n n^T`` is isotropic (``lambda_min = 0.5``) when
    walls face every direction and loses its smaller eigenvalue along a corridor, so
    ``1 - 2 lambda_min`` measures how degenerate a scan match is.

    Args:
        ranges: ``(N, R)`` ranges, m (``inf`` or ``nan``: no return).
        bearings: ``(R,)`` world-frame bearings of the rays, rad, evenly spread over 360 deg.
    """
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim == 1:
        r = r[None, :]
    b = np.asarray(bearings, dtype=np.float64).reshape(-1)
    if r.shape[1] != b.size:
        raise ValueError(f"ranges have {r.shape[1]} rays but bearings {b.size}")
    ok = np.isfinite(r)
    rr = np.where(ok, r, 0.0)
    px, py = rr * np.cos(b), rr * np.sin(b)
    tx = np.roll(px, -1, axis=1) - np.roll(px, 1, axis=1)
    ty = np.roll(py, -1, axis=1) - np.roll(py, 1, axis=1)
    r_next, r_prev = np.roll(rr, -1, axis=1), np.roll(rr, 1, axis=1)
    good = ok & np.roll(ok, -1, axis=1) & np.roll(ok, 1, axis=1) & (np.abs(r_next - r_prev) < 0.5 * rr)
    norm = np.hypot(tx, ty)
    good &= norm > 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        nx = np.where(good, -ty / norm, 0.0)
        ny = np.where(good, tx / norm, 0.0)
    m_xx, m_yy, m_xy = (nx * nx).mean(axis=1), (ny * ny).mean(axis=1), (nx * ny).mean(axis=1)
    half_tr = 0.5 * (m_xx + m_yy)
    lam_min = half_tr - np.sqrt(np.maximum(0.25 * (m_xx - m_yy) ** 2 + m_xy * m_xy, 0.0))
    return np.clip(1.0 - 2.0 * lam_min, 0.0, 1.0)


def feature_poorness(
    positions: ArrayLike, boxes: Boxes, params: SlamOdometryParams | None = None, ground_z: float = 0.0
) -> F64:
    """Feature-poorness ``(N,)`` of the surroundings of each position (see the module doc).

    Casts a level ring of ``params.scan_rays`` rays at each position's height against the
    boxes and the ground plane with the simulator's ray kernel (one serial numba call).
    """
    p = params or SlamOdometryParams()
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    dirs = ring_directions(p.scan_rays)
    n, k = pos.shape[0], dirs.shape[0]
    ranges = np.empty((n, k))
    lo = np.ascontiguousarray(boxes.lo, dtype=np.float64).reshape(-1, 3)
    hi = np.ascontiguousarray(boxes.hi, dtype=np.float64).reshape(-1, 3)
    _ring(np.ascontiguousarray(pos), np.ascontiguousarray(dirs), lo, hi, float(ground_z), p.scan_max_range, ranges)
    bearings = np.arange(k) * (2.0 * math.pi / k)
    return feature_poorness_from_scan(ranges, bearings)


@nb.njit(cache=True)
def _ring(pos: F64, dirs: F64, lo: F64, hi: F64, ground_z: float, max_range: float, out: F64) -> None:
    for i in range(pos.shape[0]):
        for j in range(dirs.shape[0]):
            out[i, j] = ray_first_hit(
                pos[i, 0], pos[i, 1], pos[i, 2], dirs[j, 0], dirs[j, 1], dirs[j, 2], lo, hi, ground_z, max_range
            )


class SlamOdometry:
    """LiDAR-SLAM pose estimates of ``n`` vehicles, stepped together.

    Args:
        params: error model.
        rng: random source (every draw comes from it: a seed reproduces a run).
        n: number of vehicles.

    Attributes:
        z_drift: ``(N,)`` current z error (estimate minus truth, without the white jitter), m.
        slide: ``(N,)`` this run's z slide speed at full feature-poorness, m/s.
    """

    def __init__(self, params: SlamOdometryParams | None, rng: np.random.Generator, n: int) -> None:
        if n < 1:
            raise ValueError(f"need at least one vehicle, got n={n}")
        self.params = params or SlamOdometryParams()
        self.rng = rng
        self.n = n
        p = self.params
        self.xy_error: F64 = rng.normal(size=(n, 2)) * p.xy_std
        self.yaw_error: F64 = rng.normal(size=n) * p.yaw_std
        self.z_drift: F64 = np.zeros(n)
        sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        self.slide: F64 = sign * rng.uniform(p.z_slide_min, p.z_slide_max, n)

    def step(self, true_pos: ArrayLike, true_yaw: ArrayLike, dt: float, feature_poorness: ArrayLike) -> SlamEstimate:
        """Advance the error processes by ``dt`` and return the pose estimate.

        Args:
            true_pos: ``(N, 3)`` true positions, m.
            true_yaw: ``(N,)`` true yaws, rad.
            dt: time since the previous estimate, s (> 0).
            feature_poorness: ``(N,)`` in ``[0, 1]`` (:func:`feature_poorness`), or a scalar.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        pos = np.asarray(true_pos, dtype=np.float64)
        if pos.shape != (self.n, 3):
            raise ValueError(f"true_pos must have shape ({self.n}, 3), got {pos.shape}")
        yaw = np.broadcast_to(np.asarray(true_yaw, dtype=np.float64), (self.n,))
        c = np.broadcast_to(np.asarray(feature_poorness, dtype=np.float64), (self.n,))
        if not np.all((c >= 0.0) & (c <= 1.0)):
            raise ValueError("feature_poorness must lie in [0, 1]")
        p, rng = self.params, self.rng
        a_xy = math.exp(-dt / p.xy_tau)
        self.xy_error = a_xy * self.xy_error + math.sqrt(1.0 - a_xy * a_xy) * p.xy_std * rng.standard_normal(
            (self.n, 2)
        )
        a_yaw = math.exp(-dt / p.yaw_tau)
        self.yaw_error = a_yaw * self.yaw_error + math.sqrt(1.0 - a_yaw * a_yaw) * p.yaw_std * rng.standard_normal(
            self.n
        )
        excess = np.clip((c - p.poor_threshold) / (1.0 - p.poor_threshold), 0.0, 1.0)
        walk = (p.z_walk + p.z_walk_poor * excess) * math.sqrt(dt) * rng.standard_normal(self.n)
        jumps = (rng.random(self.n) < p.jump_rate * excess * dt) * rng.normal(0.0, p.jump_std, self.n)
        self.z_drift = self.z_drift + self.slide * excess * dt + walk + jumps
        est = pos.copy()
        est[:, :2] += self.xy_error
        est[:, 2] += self.z_drift + p.z_noise_std * rng.standard_normal(self.n)
        est_yaw = (yaw + self.yaw_error + math.pi) % (2.0 * math.pi) - math.pi
        return SlamEstimate(est, est_yaw)
