"""Map quality against ground truth: merge-transform error, map accuracy and completeness.

In simulation the arena is known exactly: its surfaces are the faces of the scenario's
boxes and the ground plane. Two figures describe a map in the world frame:

* **accuracy**: the distance from each map point to the nearest true surface (exact, from
  the box geometry), summarised as mean, median, RMS, 95th percentile and the share within
  5 cm;
* **completeness**: the share of the true surface (sampled on a grid of ``spacing`` metres)
  that has a map point within 5 cm. Hidden surface is excluded: faces inside or against
  another box, box bottoms on the ground, ground under boxes. It is reported for vertical
  faces (walls, obstacle sides: what a VLP-16 sees best), upward faces (ground, platform
  and box tops: seen only at the edge of its +-15 degree fan, or from above) and all together.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from coopsar.geometry import Boxes
from coopsar.scenario import Scenario
from gcs.mapping.transforms import transform_error

F64 = NDArray[np.float64]

#: Distance under which a map point "covers" a true surface sample, and a point is "on" it.
TOLERANCE = 0.05


@dataclass(frozen=True)
class SurfaceSamples:
    """Grid samples of the visible true surface, with their orientation class."""

    points: F64
    vertical: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class MapAccuracy:
    """Accuracy and completeness of one map (metres, shares in 0..1)."""

    points: int
    mean: float
    median: float
    rms: float
    p95: float
    max: float
    within_tolerance: float
    completeness: float
    completeness_vertical: float
    completeness_upward: float
    tolerance: float
    surface_samples: int
    spacing: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _face_grid(lo: F64, hi: F64, axis: int, value: float, spacing: float) -> F64:
    """Grid points on the face ``x[axis] = value`` of the box ``[lo, hi]``."""
    others = [a for a in range(3) if a != axis]
    axes = []
    for a in others:
        n = max(1, int(np.ceil((hi[a] - lo[a]) / spacing)))
        axes.append(lo[a] + (np.arange(n) + 0.5) * (hi[a] - lo[a]) / n)
    u, v = np.meshgrid(axes[0], axes[1], indexing="ij")
    out = np.empty((u.size, 3))
    out[:, axis] = value
    out[:, others[0]] = u.ravel()
    out[:, others[1]] = v.ravel()
    return out


def surface_samples(scenario: Scenario, spacing: float = 0.025) -> SurfaceSamples:
    """Sample the exposed true surfaces of a scenario (box faces and the ground in the arena bounds)."""
    if not spacing > 0.0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    boxes = Boxes.from_scenario(scenario)
    ground = float(scenario.arena.min[2])
    parts: list[F64] = []
    vertical: list[NDArray[np.bool_]] = []
    eps = 1e-6
    for i in range(len(boxes)):
        lo, hi = boxes.lo[i], boxes.hi[i]
        for axis in range(3):
            for side, value in ((-1.0, lo[axis]), (1.0, hi[axis])):
                if axis == 2 and side < 0 and value <= ground + eps:
                    continue
                pts = _face_grid(lo, hi, axis, value, spacing)
                probe = pts.copy()
                probe[:, axis] += side * 1e-4
                hidden = _inside_any(probe, boxes) | (probe[:, 2] < ground)
                pts = pts[~hidden]
                parts.append(pts)
                vertical.append(np.full(len(pts), axis != 2))
    amin, amax = np.asarray(scenario.arena.min, float), np.asarray(scenario.arena.max, float)
    g = _face_grid(np.array([amin[0], amin[1], ground]), np.array([amax[0], amax[1], ground + 1.0]), 2, ground, spacing)
    probe = g.copy()
    probe[:, 2] += 1e-4
    g = g[~_inside_any(probe, boxes)]
    parts.append(g)
    vertical.append(np.zeros(len(g), bool))
    return SurfaceSamples(np.concatenate(parts), np.concatenate(vertical))


def _inside_any(points: F64, boxes: Boxes, chunk: int = 200_000) -> NDArray[np.bool_]:
    out = np.zeros(points.shape[0], bool)
    for s in range(0, points.shape[0], chunk):
        q = points[s : s + chunk, None, :]
        out[s : s + chunk] = np.all((q > boxes.lo) & (q < boxes.hi), axis=-1).any(axis=-1)
    return out


def distance_to_surfaces(points: F64, scenario: Scenario, chunk: int = 100_000) -> F64:
    """Exact distance from each point to the nearest box surface or the ground plane."""
    boxes = Boxes.from_scenario(scenario)
    ground = float(scenario.arena.min[2])
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.abs(p[:, 2] - ground)
    for s in range(0, p.shape[0], chunk):
        q = p[s : s + chunk, None, :]
        outside = np.maximum(np.maximum(boxes.lo - q, q - boxes.hi), 0.0)
        d_out = np.sqrt((outside * outside).sum(-1))
        inside = np.minimum(q - boxes.lo, boxes.hi - q).min(-1)
        d = np.where(d_out > 0.0, d_out, np.maximum(inside, 0.0))
        out[s : s + chunk] = np.minimum(out[s : s + chunk], d.min(-1)) if len(boxes) else out[s : s + chunk]
    return out


def map_accuracy(
    points_world: F64, scenario: Scenario, spacing: float = 0.025, tolerance: float = TOLERANCE
) -> MapAccuracy:
    """Accuracy and completeness of a world-frame map against the scenario's true surfaces."""
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    samples = surface_samples(scenario, spacing)
    if p.shape[0] == 0:
        nan = float("nan")
        return MapAccuracy(0, nan, nan, nan, nan, nan, 0.0, 0.0, 0.0, 0.0, tolerance, len(samples), spacing)
    d = distance_to_surfaces(p, scenario)
    near, _ = cKDTree(p).query(samples.points, distance_upper_bound=tolerance, workers=-1)
    covered = np.isfinite(near)
    v = samples.vertical

    def share(mask: NDArray[np.bool_]) -> float:
        return float(covered[mask].mean()) if mask.any() else float("nan")

    return MapAccuracy(
        points=int(p.shape[0]),
        mean=float(d.mean()),
        median=float(np.median(d)),
        rms=float(np.sqrt((d * d).mean())),
        p95=float(np.percentile(d, 95)),
        max=float(d.max()),
        within_tolerance=float((d <= tolerance).mean()),
        completeness=float(covered.mean()),
        completeness_vertical=share(v),
        completeness_upward=share(~v),
        tolerance=tolerance,
        surface_samples=len(samples),
        spacing=spacing,
    )


def merge_errors(estimated: dict[str, F64], truth: dict[str, F64]) -> dict[str, dict[str, float]]:
    """Rotation (deg) and translation (m) error of each UAV's estimated frame pose.

    Both dicts map uav id -> 4x4 pose of that UAV's odometry frame in the same frame (the
    world, or the reference UAV's frame); UAVs missing from either are skipped.
    """
    out = {}
    for uid, est in estimated.items():
        if uid in truth:
            rot, trans = transform_error(np.asarray(est), np.asarray(truth[uid]))
            out[uid] = {"rotation_deg": rot, "translation_m": trans}
    return out
