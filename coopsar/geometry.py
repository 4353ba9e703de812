"""Vectorised geometry against axis-aligned boxes (numpy only).

Everything here works on arrays: many points, segments or rays against every box of a
scenario at once. The simulator's sensors, the waypoint graph's line-of-sight edges and the
validators all use these functions, so there is one definition of "clear" in the project.

Conventions: points are ``(..., 3)`` float arrays in the world frame (ENU, metres); boxes
are held by a :class:`Boxes` with ``lo`` and ``hi`` arrays of shape ``(B, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.schema import Scenario

FloatArray = NDArray[np.float64]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Boxes:
    """A set of solid axis-aligned boxes.

    Attributes:
        lo: ``(B, 3)`` minimum corners.
        hi: ``(B, 3)`` maximum corners.
        is_floor: ``(B,)`` True for platforms, whose tops are landing surfaces.
        ids: box ids, for messages.
    """

    lo: FloatArray
    hi: FloatArray
    is_floor: NDArray[np.bool_]
    ids: tuple[str, ...] = ()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Boxes:
        boxes = scenario.arena.boxes
        lo = np.array([b.min for b in boxes], dtype=np.float64).reshape(-1, 3)
        hi = np.array([b.max for b in boxes], dtype=np.float64).reshape(-1, 3)
        is_floor = np.array([b.kind == "platform" for b in boxes], dtype=bool)
        return cls(lo, hi, is_floor, tuple(b.id for b in boxes))

    def __len__(self) -> int:
        return int(self.lo.shape[0])


def point_box_distance(points: ArrayLike, boxes: Boxes) -> FloatArray:
    """Euclidean distance from each point to each box (0 inside).

    Returns:
        ``(..., B)`` distances.
    """
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    gap = np.maximum(np.maximum(boxes.lo - p, p - boxes.hi), 0.0)
    with np.errstate(over="ignore"):  # a point ~1e160 m out is infinitely far: inf is the answer
        return np.sqrt(np.sum(gap * gap, axis=-1))


def clearance(points: ArrayLike, boxes: Boxes) -> FloatArray:
    """Distance from each point to the nearest box (``inf`` with no boxes)."""
    p = np.asarray(points, dtype=np.float64)
    if len(boxes) == 0:
        return np.full(p.shape[:-1], np.inf)
    return point_box_distance(p, boxes).min(axis=-1)


def points_in_boxes(points: ArrayLike, boxes: Boxes, margin: float = 0.0) -> NDArray[np.bool_]:
    """True where a point is inside (or within ``margin`` of) any box."""
    p = np.asarray(points, dtype=np.float64)
    if len(boxes) == 0:
        return np.zeros(p.shape[:-1], dtype=bool)
    if margin == 0.0:
        q = p[..., None, :]
        inside = np.all((q >= boxes.lo) & (q <= boxes.hi), axis=-1)
        return inside.any(axis=-1)
    return clearance(p, boxes) <= margin


def segment_box_distance(p0: ArrayLike, p1: ArrayLike, boxes: Boxes, iters: int = 48) -> FloatArray:
    """Minimum distance between each segment ``p0 -> p1`` and each box.

    The distance from a point moving along a segment to a convex set is convex in the
    segment parameter, so a golden-section search finds its minimum exactly (to ~1e-10 of
    the segment length after 48 iterations). Segments that pierce a box are detected with
    the slab test first and get 0.

    Returns:
        ``(S, B)`` distances for ``S`` segments.
    """
    a = np.atleast_2d(np.asarray(p0, dtype=np.float64))
    b = np.atleast_2d(np.asarray(p1, dtype=np.float64))
    a, b = np.broadcast_arrays(a, b)
    if len(boxes) == 0:
        return np.zeros((a.shape[0], 0))
    d = b - a
    lo = np.zeros((a.shape[0], len(boxes)))
    hi = np.ones_like(lo)

    def dist_at(t: FloatArray) -> FloatArray:
        pts = a[:, None, :] + t[..., None] * d[:, None, :]
        gap = np.maximum(np.maximum(boxes.lo - pts, pts - boxes.hi), 0.0)
        return np.sqrt(np.sum(gap * gap, axis=-1))

    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1, f2 = dist_at(x1), dist_at(x2)
    for _ in range(iters):
        left = f1 < f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + _GOLDEN * (hi - lo))
        x1n = np.where(left, hi - _GOLDEN * (hi - lo), x2)
        x1, x2 = x1n, x2n
        f_new = dist_at(np.where(left, x1, x2))
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
    best = np.minimum(np.minimum(f1, f2), np.minimum(dist_at(np.zeros_like(lo)), dist_at(np.ones_like(lo))))
    pierce = segment_hits_box(a, b, boxes)
    return np.where(pierce, 0.0, best)


def segment_hits_box(p0: ArrayLike, p1: ArrayLike, boxes: Boxes) -> NDArray[np.bool_]:
    """Slab test: does each segment intersect each box? Returns ``(S, B)`` booleans."""
    a = np.atleast_2d(np.asarray(p0, dtype=np.float64))
    b = np.atleast_2d(np.asarray(p1, dtype=np.float64))
    t_near, t_far = _slab(a, b - a, boxes)
    return (t_near <= t_far) & (t_far >= 0.0) & (t_near <= 1.0)


def segment_clear(p0: ArrayLike, p1: ArrayLike, boxes: Boxes, radius: float) -> NDArray[np.bool_]:
    """Swept-sphere test: True where a sphere of ``radius`` moving along a segment touches
    no box (strictly more than ``radius`` away everywhere). Returns ``(S,)``."""
    if len(boxes) == 0:
        return np.ones(np.atleast_2d(np.asarray(p0)).shape[0], dtype=bool)
    return segment_box_distance(p0, p1, boxes).min(axis=-1) > radius


def _slab(origins: FloatArray, dirs: FloatArray, boxes: Boxes) -> tuple[FloatArray, FloatArray]:
    """Entry and exit parameters of rays ``o + t d`` through each box: ``(R, B)`` each."""
    o = origins[:, None, :]
    d = dirs[:, None, :]
    parallel = d == 0.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / np.where(parallel, 1.0, d)
        t1 = (boxes.lo - o) * inv
        t2 = (boxes.hi - o) * inv
    # An axis the ray does not move along bounds nothing if the origin lies within that
    # slab (faces included), and excludes the box otherwise.
    within = (o >= boxes.lo) & (o <= boxes.hi)
    tmin = np.where(parallel, np.where(within, -np.inf, np.inf), np.minimum(t1, t2))
    tmax = np.where(parallel, np.where(within, np.inf, -np.inf), np.maximum(t1, t2))
    return tmin.max(axis=-1), tmax.min(axis=-1)


def raycast(origins: ArrayLike, dirs: ArrayLike, boxes: Boxes, max_range: float = np.inf) -> FloatArray:
    """Range along each unit-direction ray to the first box surface.

    Rays starting inside a box return 0. Misses return ``inf`` (or ``max_range`` if finite
    ranges are wanted, clip afterwards).

    Args:
        origins: ``(R, 3)`` ray origins (broadcast against ``dirs``).
        dirs: ``(R, 3)`` unit directions.
        boxes: the boxes to hit.
        max_range: hits beyond this are misses.

    Returns:
        ``(R,)`` ranges.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    o, d = np.broadcast_arrays(o, d)
    shape = o.shape[:-1]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    if len(boxes) == 0:
        return np.full(shape, np.inf)
    t_near, t_far = _slab(o, d, boxes)
    hit = (t_near <= t_far) & (t_far >= 0.0)
    t = np.where(hit, np.maximum(t_near, 0.0), np.inf)
    r = t.min(axis=-1)
    r = np.where(r > max_range, np.inf, r)
    return r.reshape(shape)


#: A platform top this far above a point still counts as the floor under it (a UAV resting
#: on a platform sits exactly on its top; ray-cast hits land within rounding of it).
FLOOR_TOLERANCE = 1e-6


def floor_height(points: ArrayLike, boxes: Boxes, ground: float = 0.0) -> FloatArray:
    """Height of the floor under each point: the ground or the highest platform top below it.

    Args:
        points: ``(..., 3)`` positions, or ``(..., 2)`` ``(x, y)`` columns. With a z, a
            platform is the floor only for points at or above its top (within
            :data:`FLOOR_TOLERANCE`): a raised slab (a mezzanine) is a ceiling, not the floor,
            for a UAV flying under it. Without a z the answer is the floor seen from above,
            the highest platform top over ``(x, y)``.
        boxes: the scenario's boxes (platforms are ``is_floor``).
        ground: the ground height.

    Returns:
        ``(...)`` floor heights.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] not in (2, 3):
        raise ValueError(f"floor_height needs (..., 2) or (..., 3) points, got shape {p.shape}")
    if not boxes.is_floor.any():
        return np.full(p.shape[:-1], ground)
    lo, hi = boxes.lo[boxes.is_floor], boxes.hi[boxes.is_floor]
    q = p[..., None, :]
    over = np.all((q[..., :2] >= lo[:, :2]) & (q[..., :2] <= hi[:, :2]), axis=-1)
    if p.shape[-1] == 3:
        over &= hi[:, 2] <= q[..., 2] + FLOOR_TOLERANCE
    tops = np.where(over, hi[:, 2], ground)
    return np.maximum(tops.max(axis=-1), ground)


def platform_containing(points: ArrayLike, boxes: Boxes) -> NDArray[np.int64]:
    """Index into ``boxes`` of a platform each ``(..., 3)`` point is inside (below its top), or -1."""
    p = np.asarray(points, dtype=np.float64)
    if not boxes.is_floor.any():
        return np.full(p.shape[:-1], -1, dtype=np.int64)
    idx = np.flatnonzero(boxes.is_floor)
    q = p[..., None, :]
    lo, hi = boxes.lo[idx], boxes.hi[idx]
    inside = np.all(q >= lo, axis=-1) & np.all(q[..., :2] <= hi[:, :2], axis=-1)
    inside &= q[..., 2] < hi[:, 2] - FLOOR_TOLERANCE
    first = np.where(inside.any(axis=-1), np.argmax(inside, axis=-1), -1)
    return np.where(first >= 0, idx[np.maximum(first, 0)], -1)
