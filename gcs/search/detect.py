"""One detection pass over a world-frame cloud: subtract, cluster, classify, localise.

1. **Subtract** the known structure (:func:`gcs.search.structure.residual`). LiDAR points
   within ``margin`` of it are structure; a depth-camera point's tolerance widens with the
   range it was seen from (:func:`point_margins`: the stereo error grows as ``c z^2``).
2. **Cluster** the rest with open3d's DBSCAN (density-based: no cluster count to guess,
   and the sparse leftovers of misregistered walls fall out as noise).
3. **Classify** each cluster by its oriented box: the rectangle of least area round its
   footprint (searched over yaw; a half-seen L-shaped footprint still gives the object's
   axes) and its height above the surface it rests on, against the known target models
   (:data:`coopsar.objects.DEFAULT_SIZES`: the competition's targets are known objects);
   over depth-camera points the extent runs between quantiles (:func:`robust_bounds`).
   Sizes are checked with tolerances that allow for a side the sensors did not see; a
   cluster that fits no model (furniture, rubble) is not reported.
4. **Localise** at the footprint centre on the support surface (the scenario's targets
   are given that way). When the axis the sensors mostly looked along (the larger
   component of the cluster's mean view direction) is seen shorter than the model, only
   the near face was seen: the centre is put half the model's size behind that face. A
   short extent across the line of sight was cut by an occluder at an unknown end: the
   middle of what was seen is kept.

The confidence of one detection grows with how well the box fits the model and with the
number of points; :mod:`gcs.search.fusion` combines detections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import Boxes
from coopsar.objects import DEFAULT_SIZES
from coopsar.scenario import Scenario
from gcs.search.structure import residual, support_height

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class DetectorConfig:
    """Detection settings.

    Attributes:
        margin: points within this of the known structure are structure, m (LiDAR noise
            1.5 cm, altitude residual 2 cm, merge error a few cm).
        eps: DBSCAN neighbourhood radius, m (a few map voxels: 5 cm voxels).
        min_points: DBSCAN core-point count.
        min_cluster: clusters with fewer points are ignored.
        max_gap: a resting target's lowest points are at most this far above its support, m.
        min_confidence: detections below this are dropped.
        link: unclassified clusters this close (bounding-box gap, m) are tried together
            (:func:`fragments`); below the placement gap between objects.
        depth_noise: ``c`` of the depth camera's error ``sigma_z = c z^2``, 1/m (D455: 2 %
            RMS at 4 m, 0.005; :class:`sim.sensors.depth.DepthCameraParams` models the same).
        depth_sigmas: a depth point seen at range ``r`` is structure within
            ``hypot(margin, depth_sigmas * c r^2)`` (3: 0.073 m at 1 m, 0.087 at 2 m,
            0.15 at 3 m); see :func:`point_margins`.
        depth_trim: a cluster's extent over its depth points runs from this quantile to
            ``1 -`` it along each axis, not extreme to extreme (:func:`robust_bounds`).
    """

    margin: float = 0.07
    eps: float = 0.12
    min_points: int = 6
    min_cluster: int = 25
    max_gap: float = 0.2
    min_confidence: float = 0.3
    link: float = 0.25
    depth_noise: float = 0.005
    depth_sigmas: float = 3.0
    depth_trim: float = 0.05


@dataclass(frozen=True)
class Model:
    """A target model: envelope (length >= width, height) and per-axis acceptance ranges."""

    kind: str
    pose: str | None
    size: tuple[float, float, float]
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]


def _models() -> tuple[Model, ...]:
    box = DEFAULT_SIZES["box"]
    lying = DEFAULT_SIZES["mannequin/lying"]
    standing = DEFAULT_SIZES["mannequin/standing"]
    return (
        # A box's top is what the sensors see first (they fly above it), so its seen height
        # is its height give or take the noise: 0.27-0.37 m over 77 box detections on the
        # issue-25 development buildings. A lying person's head seen alone (0.21 m) read
        # 0.22 m and was called a box under the old 0.18 m floor (rooms 613's one FP).
        Model("box", None, box, (0.15, box[0] + 0.12), (0.05, box[1] + 0.12), (box[2] - 0.06, box[2] + 0.1)),
        Model(
            "mannequin",
            "lying",
            lying,
            (lying[0] - 0.5, lying[0] + 0.3),
            (0.1, lying[1] + 0.2),
            (0.12, lying[2] + 0.15),
        ),
        Model(
            "mannequin",
            "standing",
            standing,
            (0.15, standing[0] + 0.25),
            (0.05, standing[1] + 0.25),
            (standing[2] - 0.4, standing[2] + 0.25),
        ),
    )


MODELS = _models()


@dataclass
class Detection:
    """One classified cluster.

    Attributes:
        kind: ``mannequin`` or ``box``.
        pose: ``lying``/``standing`` for a mannequin, else ``None``.
        position: footprint centre on its support surface, world frame.
        yaw: the footprint rectangle's length axis, radians in ``[0, pi)``.
        extent: seen ``(length, width, height)``, m.
        points: cluster size.
        confidence: in ``(0, 1)``.
    """

    kind: str
    pose: str | None
    position: tuple[float, float, float]
    yaw: float
    extent: tuple[float, float, float]
    points: int
    confidence: float


def min_area_rectangle(xy: F64, step_deg: float = 3.0) -> tuple[float, F64, F64]:
    """Yaw in ``[0, pi/2)`` of the least-area rectangle round ``xy`` and its ``lo``/``hi`` in that frame."""
    best: tuple[float, float, F64, F64] | None = None
    for deg in np.arange(0.0, 90.0, step_deg):
        a = math.radians(deg)
        r = xy @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        lo, hi = r.min(axis=0), r.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0] - 1e-9:
            best = (area, a, lo, hi)
    assert best is not None
    return best[1], best[2], best[3]


def _fit(model: Model, seen: tuple[float, float, float]) -> float:
    """How well a seen ``(length, width, height)`` matches ``model`` (1 perfect, 0 outside)."""
    ranges = (model.length, model.width, model.height)
    if not all(lo <= v <= hi for v, (lo, hi) in zip(seen, ranges, strict=True)):
        return 0.0
    # Height is always seen whole; length and width may be half-seen: weigh height most.
    err = [(seen[2] - model.size[2]) / max(model.size[2], 0.1)]
    err += [0.5 * max(0.0, seen[i] - model.size[i]) / model.size[i] for i in (0, 1)]
    err += [0.25 * max(0.0, model.size[i] - seen[i]) / model.size[i] for i in (0, 1)]
    return float(math.exp(-4.0 * sum(e * e for e in err)))


def classify(seen: tuple[float, float, float]) -> tuple[Model | None, float]:
    """The model that ``seen`` fits best, and the fit (``None, 0`` when none)."""
    scored = [(m, _fit(m, seen)) for m in MODELS]
    m, f = max(scored, key=lambda t: t[1])
    return (m, f) if f > 0.0 else (None, 0.0)


def _complete(lo: float, hi: float, size: float, view: float) -> float:
    """Centre along one axis of an object of ``size`` seen over ``[lo, hi]`` from the ``view`` side."""
    if hi - lo >= size - 0.02 or abs(view) < 0.05:
        return 0.5 * (lo + hi)
    return hi - size / 2 if view > 0 else lo + size / 2


def robust_bounds(values: F64, depth: NDArray[np.bool_] | None, trim: float) -> tuple[F64, F64]:
    """Per-column ``lo``/``hi`` of ``values`` ``(N, D)``: the extremes of the LiDAR rows, widened
    to the ``trim`` / ``1 - trim`` quantiles of the depth-camera rows (``depth``), not their
    extremes. The stereo error (2-4.5 cm at 2-3 m, along the ray) scatters a few of the
    thousands of depth points a target collects well past its faces; their extremes made
    sapience's 0.4 x 0.3 m boxes read 0.54 x 0.38 m, outside the box model."""
    if depth is None or not depth.any():
        return values.min(axis=0), values.max(axis=0)
    dq = np.quantile(values[depth], [trim, 1.0 - trim], axis=0)
    if depth.all():
        return dq[0], dq[1]
    lidar = values[~depth]
    return np.minimum(lidar.min(axis=0), dq[0]), np.maximum(lidar.max(axis=0), dq[1])


def describe(
    cluster: F64,
    views: F64 | None,
    boxes: Boxes,
    ground_z: float,
    cfg: DetectorConfig,
    depth: NDArray[np.bool_] | None = None,
) -> Detection | None:
    """Classify and place one cluster (``None``: it fits no target model); ``depth`` marks
    its depth-camera points, whose extent is read robustly (:func:`robust_bounds`)."""
    zmin = float(cluster[:, 2].min())
    zmax = float(robust_bounds(cluster[:, 2:3], depth, cfg.depth_trim)[1][0])
    centre = cluster[:, :2].mean(axis=0)
    support = support_height(centre, zmin + 0.02, boxes, ground_z)
    if zmin - support > cfg.max_gap:
        return None  # floating: a table top, a shelf, an overhang
    yaw, lo, hi = min_area_rectangle(cluster[:, :2] - centre)
    if depth is not None and depth.any():
        a = yaw
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        lo, hi = robust_bounds((cluster[:, :2] - centre) @ rot, depth, cfg.depth_trim)
    ext = hi - lo
    swap = ext[1] > ext[0]
    if swap:
        yaw += math.pi / 2
        lo, hi, ext = lo[::-1] * np.array([1.0, -1.0]), hi[::-1] * np.array([1.0, -1.0]), ext[::-1]
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    seen = (float(ext[0]), float(ext[1]), zmax - support)
    model, fit = classify(seen)
    if model is None:
        return None
    c, s = math.cos(yaw), math.sin(yaw)
    axes = np.array([[c, s], [-s, c]])  # rows: the length axis, the width axis
    seen_from = views is not None and views.shape[0] == cluster.shape[0]
    v = views[:, :2].mean(axis=0) @ axes.T if seen_from else np.zeros(2)  # type: ignore[index]
    # Only the axis the sensors looked along hides the far side (self-occlusion); a short
    # extent across the line of sight was cut by something else, at an unknown end.
    along = 0 if abs(v[0]) >= abs(v[1]) else 1
    local = np.array([_complete(lo[i], hi[i], model.size[i], float(v[i]) if i == along else 0.0) for i in (0, 1)])
    xy = centre + local @ axes
    confidence = fit * (1.0 - math.exp(-cluster.shape[0] / 60.0))
    if confidence < cfg.min_confidence:
        return None
    return Detection(
        kind=model.kind,
        pose=model.pose,
        position=(float(xy[0]), float(xy[1]), support),
        yaw=float(yaw % math.pi),
        extent=seen,
        points=int(cluster.shape[0]),
        confidence=float(confidence),
    )


def point_margins(ranges: F64 | None, n: int, cfg: DetectorConfig) -> F64:
    """Per-point structure tolerance, m: ``cfg.margin`` for LiDAR points (``nan`` range, or
    ``ranges`` ``None``), ``hypot(margin, depth_sigmas * depth_noise * r^2)`` for a depth
    point seen at range ``r``: the LiDAR's own allowance (noise, altitude residual, merge
    error) plus the stereo error, which dominates past 2 m. A fixed margin would either
    leave a fuzz of noisy wall and floor points 3 m away (which cluster into false
    objects) or swallow the lower half of a box seen from 1 m."""
    m = np.full(n, cfg.margin)
    if ranges is None:
        return m
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    if r.shape != (n,):
        raise ValueError(f"ranges must be ({n},), got shape {r.shape}")
    depth = np.isfinite(r)
    m[depth] = np.hypot(cfg.margin, cfg.depth_sigmas * cfg.depth_noise * r[depth] ** 2)
    return m


def cluster_labels(points: F64, eps: float, min_points: int) -> NDArray[np.int64]:
    """open3d DBSCAN labels (``-1``: noise)."""
    import open3d as o3d

    if points.shape[0] == 0:
        return np.zeros(0, np.int64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    return np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False), dtype=np.int64)


def detect(
    points: F64,
    scenario: Scenario,
    views: F64 | None = None,
    config: DetectorConfig | None = None,
    ranges: F64 | None = None,
) -> list[Detection]:
    """Targets in a world-frame cloud ``(N, 3)`` of ``scenario``'s building.

    Args:
        points: the cloud (merged map, or one UAV's cloud placed by its prior).
        scenario: the building: only its structure (boxes, ground, bounds) is used, never
            its ``targets`` or ``clutter``.
        views: ``(N, 3)`` unit directions from each point towards the sensor that saw it
            (the merged map's normals; a depth point's camera ray); without them,
            half-seen objects are placed at the middle of what was seen.
        config: settings.
        ranges: ``(N,)`` range each point was seen at by the depth camera, ``nan`` for LiDAR
            points; ``None``: all LiDAR. Two things differ for depth points: the structure
            tolerance (:func:`point_margins`) and a cluster's extent over them
            (:func:`robust_bounds`); clustering, models and localisation are the same.

    Raises:
        ValueError: ``points``, ``views`` or ``ranges`` of the wrong shape.
    """
    cfg = config or DetectorConfig()
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    if views is not None and np.shape(views) != p.shape:
        raise ValueError(f"views must match points {p.shape}, got shape {np.shape(views)}")
    keep = residual(p, scenario, point_margins(ranges, p.shape[0], cfg))
    rest_depth = None if ranges is None else np.isfinite(np.asarray(ranges, dtype=np.float64).reshape(-1))[keep]
    rest = p[keep]
    rest_views = None if views is None else np.asarray(views, dtype=np.float64)[keep]
    labels = cluster_labels(rest, cfg.eps, cfg.min_points)
    boxes = Boxes.from_scenario(scenario)
    ground = float(scenario.arena.min[2])

    def look(idx: NDArray[np.int64]) -> Detection | None:
        views_i = None if rest_views is None else rest_views[idx]
        return describe(rest[idx], views_i, boxes, ground, cfg, None if rest_depth is None else rest_depth[idx])

    out: list[Detection] = []
    left: list[NDArray[np.int64]] = []
    for lab in range(int(labels.max(initial=-1)) + 1):
        idx = np.flatnonzero(labels == lab)
        d = look(idx) if idx.size >= cfg.min_cluster else None
        if d is not None:
            out.append(d)
        else:
            left.append(idx)
    for group in fragments(rest, left, cfg.link):
        d = look(np.concatenate(group)) if sum(g.size for g in group) >= cfg.min_cluster else None
        if d is not None:
            out.append(d)
    return out


def fragments(points: F64, clusters: list[NDArray[np.int64]], link: float) -> list[list[NDArray[np.int64]]]:
    """Groups of two or more unclassified clusters whose bounding boxes are within ``link`` m.

    A half-occluded person is often seen as pieces (legs, torso, head apart where the
    occluded strip between them left no returns); each piece fits no model, their union
    does. Objects placed apart by more than ``link`` are never joined.
    """
    if len(clusters) < 2:
        return []
    lo = np.array([points[c].min(axis=0) for c in clusters])
    hi = np.array([points[c].max(axis=0) for c in clusters])
    gap = np.maximum(np.maximum(lo[:, None] - hi[None], lo[None] - hi[:, None]), 0.0)
    near = np.sqrt((gap * gap).sum(axis=-1)) <= link
    parent = list(range(len(clusters)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in zip(*np.nonzero(np.triu(near, 1)), strict=True):
        parent[root(int(i))] = root(int(j))
    groups: dict[int, list[NDArray[np.int64]]] = {}
    for i, c in enumerate(clusters):
        groups.setdefault(root(i), []).append(c)
    return [g for g in groups.values() if len(g) > 1]
