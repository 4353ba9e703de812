"""The known structure (walls, floors, platforms) subtracted from a world-frame cloud.

The scenario's boxes and ground plane are what the operator knew before the flight (the
building's plan, the map prior). A return within ``margin`` of one of their surfaces is
structure; what is left is whatever the plan does not hold: people, boxes, furniture,
rubble, and the odd misregistered wall point (which clustering and classification reject).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import Boxes
from coopsar.scenario import Scenario

F64 = NDArray[np.float64]


@nb.njit(cache=True, parallel=True)
def _far_from(p: F64, lo: F64, hi: F64, ground_z: float, margins: F64, out: NDArray[np.bool_]) -> None:
    for i in nb.prange(p.shape[0]):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        margin = margins[i]
        far = abs(z - ground_z) > margin
        m2 = margin * margin
        b = 0
        while far and b < lo.shape[0]:
            gx = max(lo[b, 0] - x, 0.0, x - hi[b, 0])
            gy = max(lo[b, 1] - y, 0.0, y - hi[b, 1])
            gz = max(lo[b, 2] - z, 0.0, z - hi[b, 2])
            if gx * gx + gy * gy + gz * gz <= m2:
                far = False
            b += 1
        out[i] = far


def far_from_structure(points: F64, boxes: Boxes, ground_z: float, margin: float | F64) -> NDArray[np.bool_]:
    """True where a point is farther than ``margin`` from every structure box and the ground plane.

    ``margin`` is one tolerance for all points, or ``(N,)``, one per point (a depth-camera
    point's grows with the range it was seen from: :func:`gcs.search.detect.point_margins`).

    A point inside a box counts as on it (distance 0): noise and registration push wall
    returns a little inside. One parallel numba pass with an early exit per point: the
    final sapience map (220 000 points) takes milliseconds, where numpy's points x boxes
    arrays took seconds.
    """
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    out = np.empty(p.shape[0], dtype=np.bool_)
    lo = np.ascontiguousarray(boxes.lo, dtype=np.float64).reshape(-1, 3)
    hi = np.ascontiguousarray(boxes.hi, dtype=np.float64).reshape(-1, 3)
    m = np.ascontiguousarray(np.broadcast_to(np.asarray(margin, dtype=np.float64), (p.shape[0],)))
    _far_from(p, lo, hi, float(ground_z), m, out)
    return out


def residual(points: F64, scenario: Scenario, margin: float | F64) -> NDArray[np.bool_]:
    """True for points farther than ``margin`` (one, or one per point) from the known structure
    and inside the arena."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = np.array(scenario.arena.min), np.array(scenario.arena.max)
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    return inside & far_from_structure(p, Boxes.from_scenario(scenario), float(scenario.arena.min[2]), margin)


def support_height(xy: F64, below: float, boxes: Boxes, ground_z: float) -> float:
    """Height of the highest known surface under ``xy`` at or below ``below`` (a floor, a
    platform or an obstacle top; the ground otherwise): where a found object rests."""
    if len(boxes) == 0:
        return ground_z
    over = np.all((boxes.lo[:, :2] <= xy) & (boxes.hi[:, :2] >= xy), axis=1)
    tops = boxes.hi[over & (boxes.hi[:, 2] <= below), 2]
    return float(max(ground_z, float(tops.max()))) if tops.size else ground_z
