"""The scenario geometry as flat float64 arrays, ready for the numba kernels.

:class:`coopsar.geometry.Boxes` is the project's one definition of the solid geometry; this
module only lays it out for the simulator's kernels and adds the two surfaces the boxes do
not hold: the ground plane (``arena.min[2]``) and the flyable bounds of the arena.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import Boxes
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
        boxes: the source :class:`Boxes`, for callers that use :mod:`coopsar.geometry`.
    """

    lo: F64
    hi: F64
    is_floor: NDArray[np.bool_]
    ground_z: float
    bounds_lo: F64
    bounds_hi: F64
    boxes: Boxes

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SimScene:
        boxes = Boxes.from_scenario(scenario)
        return cls(
            lo=np.ascontiguousarray(boxes.lo, dtype=np.float64).reshape(-1, 3),
            hi=np.ascontiguousarray(boxes.hi, dtype=np.float64).reshape(-1, 3),
            is_floor=np.ascontiguousarray(boxes.is_floor, dtype=np.bool_),
            ground_z=float(scenario.arena.min[2]),
            bounds_lo=np.asarray(scenario.arena.min, dtype=np.float64),
            bounds_hi=np.asarray(scenario.arena.max, dtype=np.float64),
            boxes=boxes,
        )
