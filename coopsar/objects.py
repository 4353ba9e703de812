"""The solid shapes of a scenario's targets and clutter, as axis-aligned boxes.

Targets (mannequins, boxes) and clutter (debris, furniture) are real solids in the
simulated building: the depth camera, the planar scan and the 3-D LiDAR see them and the
UAVs can hit them. They are *not* structure: :meth:`coopsar.geometry.Boxes.from_scenario`
(the map prior, the waypoint graph's line of sight, the validators' free space) leaves
them out, because a real search does not know where the people are.

Each kind is a few boxes given as fractions of its envelope ``(length, width, height)``
in a local frame (x along the length, y across, z up, origin at the footprint's centre
on the supporting surface); :func:`object_parts` scales, turns (quarter turns only, so
the parts stay axis-aligned and the ray caster stays exact) and places them. A person is
three boxes (legs, torso, head) rather than one so that its cloud has a person's profile.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import Boxes
from coopsar.schema import Clutter, Scenario, Target, Vec3

F64 = NDArray[np.float64]

#: Default envelopes (length, width, height), metres. A mannequin is an adult (1.75 m);
#: the box is the assumed competition carton (the paper gives no size). Clutter is sized
#: like the furniture and rubble of an office building.
DEFAULT_SIZES: dict[str, Vec3] = {
    "mannequin/lying": (1.75, 0.5, 0.25),
    "mannequin/standing": (0.5, 0.3, 1.75),
    "box": (0.4, 0.3, 0.3),
    "debris": (1.0, 0.8, 0.4),
    "table": (1.2, 0.7, 0.75),
    "chair": (0.45, 0.45, 0.9),
    "cabinet": (0.8, 0.4, 1.2),
}

_Part = tuple[float, float, float, float, float, float]  # x0, x1, y0, y1, z0, z1 as fractions

_LEG = 0.06  # fraction of a table's length/width taken by a leg
PARTS: dict[str, tuple[_Part, ...]] = {
    "mannequin/lying": (
        (0.0, 0.5, 0.12, 0.88, 0.0, 0.75),  # legs
        (0.5, 0.86, 0.0, 1.0, 0.0, 1.0),  # torso
        (0.86, 1.0, 0.3, 0.7, 0.0, 0.85),  # head
    ),
    "mannequin/standing": (
        (0.15, 0.85, 0.1, 0.9, 0.0, 0.5),
        (0.0, 1.0, 0.0, 1.0, 0.5, 0.86),
        (0.3, 0.7, 0.15, 0.85, 0.86, 1.0),
    ),
    "box": ((0.0, 1.0, 0.0, 1.0, 0.0, 1.0),),
    "debris": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.3),
        (0.1, 0.6, 0.2, 0.9, 0.3, 1.0),
        (0.6, 0.95, 0.0, 0.5, 0.3, 0.7),
    ),
    "table": (
        (0.0, 1.0, 0.0, 1.0, 0.94, 1.0),
        (0.0, _LEG, 0.0, _LEG, 0.0, 0.94),
        (1 - _LEG, 1.0, 0.0, _LEG, 0.0, 0.94),
        (0.0, _LEG, 1 - _LEG, 1.0, 0.0, 0.94),
        (1 - _LEG, 1.0, 1 - _LEG, 1.0, 0.0, 0.94),
    ),
    "chair": (
        (0.0, 1.0, 0.0, 1.0, 0.47, 0.53),
        (0.0, 1.0, 0.88, 1.0, 0.53, 1.0),
        (0.0, 0.1, 0.0, 0.1, 0.0, 0.47),
        (0.9, 1.0, 0.0, 0.1, 0.0, 0.47),
        (0.0, 0.1, 0.9, 1.0, 0.0, 0.47),
        (0.9, 1.0, 0.9, 1.0, 0.0, 0.47),
    ),
    "cabinet": ((0.0, 1.0, 0.0, 1.0, 0.0, 1.0),),
}


def shape_key(obj: Target | Clutter) -> str:
    """The :data:`PARTS` / :data:`DEFAULT_SIZES` key of an object (a mannequin's pose included)."""
    if isinstance(obj, Target) and obj.kind == "mannequin":
        return f"mannequin/{obj.pose or 'lying'}"
    return obj.kind


def object_size(obj: Target | Clutter) -> Vec3:
    """The object's envelope ``(length, width, height)``: its own ``size`` or its kind's default."""
    return obj.size if obj.size is not None else DEFAULT_SIZES[shape_key(obj)]


def object_parts(obj: Target | Clutter) -> tuple[F64, F64]:
    """World-frame ``(lo, hi)`` corners ``(P, 3)`` of the object's boxes."""
    length, width, height = object_size(obj)
    frac = np.array(PARTS[shape_key(obj)], dtype=np.float64)
    lx = (frac[:, 0:2] - 0.5) * length
    ly = (frac[:, 2:4] - 0.5) * width
    z = frac[:, 4:6] * height
    quarter = round(obj.yaw / (math.pi / 2)) % 4
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter]
    wx = c * lx[:, :, None] - s * ly[:, None, :]  # every corner combination (P, 2, 2)
    wy = s * lx[:, :, None] + c * ly[:, None, :]
    px, py, pz = obj.position
    lo = np.stack([wx.min(axis=(1, 2)) + px, wy.min(axis=(1, 2)) + py, z[:, 0] + pz], axis=1)
    hi = np.stack([wx.max(axis=(1, 2)) + px, wy.max(axis=(1, 2)) + py, z[:, 1] + pz], axis=1)
    return lo, hi


def object_envelope(obj: Target | Clutter) -> tuple[F64, F64]:
    """World-frame ``(lo, hi)`` ``(3,)`` of the object's bounding box."""
    lo, hi = object_parts(obj)
    return lo.min(axis=0), hi.max(axis=0)


def world_objects(scenario: Scenario) -> Boxes:
    """Every target's and clutter object's boxes (ids ``target:<id>:<k>``, ``clutter:<id>:<k>``)."""
    los, his, ids = [], [], []
    for group, objs in (("target", scenario.targets), ("clutter", scenario.clutter)):
        for obj in objs:
            lo, hi = object_parts(obj)
            los.append(lo)
            his.append(hi)
            ids += [f"{group}:{obj.id}:{k}" for k in range(lo.shape[0])]
    if not los:
        empty = np.zeros((0, 3))
        return Boxes(empty, empty.copy(), np.zeros(0, bool), ())
    lo = np.concatenate(los)
    return Boxes(lo, np.concatenate(his), np.zeros(lo.shape[0], bool), tuple(ids))
