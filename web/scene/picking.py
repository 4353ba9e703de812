"""Turn a click ray into a point on the floor (the ground or the platform under it).

The 3-D editor adds a node where the operator clicks: the ray from the camera meets either
the ground plane or the first box surface. A hit on a platform top is a floor; a hit on a
wall or obstacle is reported with that box's id so the editor can say why nothing was added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from coopsar.geometry import Boxes, floor_height, point_box_distance, raycast


@dataclass(frozen=True)
class FloorHit:
    """Where a click ray met the scene.

    Attributes:
        point: the hit point in world coordinates.
        floor_z: height of the floor under the point (ground or platform top).
        box_id: id of the wall/obstacle hit instead of a floor, else ``None``.
    """

    point: tuple[float, float, float]
    floor_z: float
    box_id: str | None

    @property
    def on_floor(self) -> bool:
        return self.box_id is None


def pick_floor(origin: ArrayLike, direction: ArrayLike, boxes: Boxes, ground_z: float = 0.0) -> FloorHit | None:
    """First intersection of a ray with the ground plane or a box.

    Args:
        origin: ray origin (camera position).
        direction: ray direction (need not be unit length).
        boxes: the arena's boxes.
        ground_z: the ground height (the arena's minimum z).

    Returns:
        The hit, or ``None`` when the ray goes up into empty space.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(d))
    if norm == 0.0 or not np.all(np.isfinite(d)):
        return None
    d = d / norm
    t_ground = (ground_z - o[2]) / d[2] if d[2] < 0.0 else np.inf
    if t_ground < 0.0:
        t_ground = np.inf
    t_box = float(raycast(o[None], d[None], boxes)[0]) if len(boxes) else np.inf
    t = min(t_ground, t_box)
    if not np.isfinite(t):
        return None
    p = o + t * d
    floor = float(floor_height(p[None], boxes, ground=ground_z)[0])
    if t_box < t_ground:
        dist = point_box_distance(p[None], boxes)[0]
        touching = np.flatnonzero(dist <= 1e-6)
        on_top_of_floor = any(boxes.is_floor[i] and abs(p[2] - boxes.hi[i, 2]) <= 1e-6 for i in touching)
        if not on_top_of_floor:
            hit = touching[0] if touching.size else int(np.argmin(dist))
            return FloorHit((float(p[0]), float(p[1]), float(p[2])), floor, boxes.ids[hit] if boxes.ids else str(hit))
    return FloorHit((float(p[0]), float(p[1]), float(p[2])), floor, None)
