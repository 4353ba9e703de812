"""The scenario geometry as flat float64 arrays, ready for the numba kernels.

:class:`coopsar.geometry.Boxes` is the project's one definition of the solid structure; this
module lays it out for the simulator's kernels and adds what the boxes do not hold: the
ground plane (``arena.min[2]``), the flyable bounds of the arena, and the targets and
clutter (:mod:`coopsar.objects`). Those are in ``lo``/``hi`` (every sensor sees them, the
vehicles can hit them) but not in ``boxes``, which stays the known structure (the SLAM
model's feature count and the goal sampler use it, like the map prior and the graph).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import Boxes
from coopsar.objects import world_objects
from coopsar.scenario import Scenario

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SimScene:
    """Geometry of one scenario for ray casting, contact and collision.

    Attributes:
        lo: ``(B, 3)`` box minimum corners (C-contiguous float64).
        hi: ``(B, 3)`` box maximum corners.
        is_floor: ``(B,)`` True for platforms: their tops are floors (landing surfaces).
        ground_z: height of the ground plane, metres (``arena.min[2]``).
        bounds_lo: ``(3,)`` minimum corner of the flyable arena.
        bounds_hi: ``(3,)`` maximum corner of the flyable arena.
        boxes: the scenario's structure as :class:`Boxes` (walls, obstacles, platforms;
            not the targets and clutter), for callers that use :mod:`coopsar.geometry`.
        n_structure: the first ``n_structure`` rows of ``lo``/``hi`` are ``boxes``; the rest
            are the targets' and clutter's parts.
    """

    lo: F64
    hi: F64
    is_floor: NDArray[np.bool_]
    ground_z: float
    bounds_lo: F64
    bounds_hi: F64
    boxes: Boxes
    n_structure: int

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SimScene:
        boxes = Boxes.from_scenario(scenario)
        objects = world_objects(scenario)
        return cls(
            lo=np.ascontiguousarray(np.concatenate([boxes.lo.reshape(-1, 3), objects.lo]), dtype=np.float64),
            hi=np.ascontiguousarray(np.concatenate([boxes.hi.reshape(-1, 3), objects.hi]), dtype=np.float64),
            is_floor=np.ascontiguousarray(np.concatenate([boxes.is_floor, objects.is_floor]), dtype=np.bool_),
            ground_z=float(scenario.arena.min[2]),
            bounds_lo=np.asarray(scenario.arena.min, dtype=np.float64),
            bounds_hi=np.asarray(scenario.arena.max, dtype=np.float64),
            boxes=boxes,
            n_structure=len(boxes),
        )
