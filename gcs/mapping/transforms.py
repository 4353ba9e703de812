"""Rigid-transform helpers: 4-DOF poses (x, y, z, yaw) and 4x4 matrices.

The link and the scenario speak 4-DOF poses (gravity-aligned frames); registration returns
full 6-DOF matrices. These helpers convert between the two and measure differences.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def yaw_matrix(yaw: float) -> F64:
    """3x3 rotation about +z by ``yaw`` radians."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_to_matrix(pose: Sequence[float]) -> F64:
    """4x4 homogeneous transform of a pose ``(x, y, z, yaw)``."""
    if len(pose) != 4:
        raise ValueError(f"a pose is (x, y, z, yaw), got {len(pose)} values")
    m = np.eye(4)
    m[:3, :3] = yaw_matrix(float(pose[3]))
    m[:3, 3] = [float(pose[0]), float(pose[1]), float(pose[2])]
    return m


def matrix_to_pose(m: F64) -> tuple[float, float, float, float]:
    """The 4-DOF pose nearest a 4x4 transform (its translation and the yaw of its x axis)."""
    yaw = math.atan2(m[1, 0], m[0, 0])
    return float(m[0, 3]), float(m[1, 3]), float(m[2, 3]), yaw


def rotation_angle_deg(r: F64) -> float:
    """Angle of a 3x3 rotation matrix, degrees (0..180)."""
    c = (np.trace(r[:3, :3]) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, float(c)))))


def tilt_deg(m: F64) -> float:
    """How far a transform's z axis leans from vertical, degrees (roll/pitch content)."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(m[2, 2])))))


def transform_error(estimate: F64, truth: F64) -> tuple[float, float]:
    """Rotation error (degrees) and translation error (metres) of ``estimate`` against ``truth``."""
    d = np.linalg.inv(truth) @ estimate
    return rotation_angle_deg(d), float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))


def apply(m: F64, points: F64) -> F64:
    """Transform ``(N, 3)`` points by a 4x4 matrix."""
    p = np.asarray(points, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def parse_pose(text: str) -> tuple[float, float, float, float]:
    """Parse ``"x,y,z,yaw_deg"`` (yaw in degrees, as typed on a command line) to a pose in radians.

    Raises:
        ValueError: unless it is four comma-separated finite numbers.
    """
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"prior {text!r}: expected four numbers x,y,z,yaw_deg") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"prior {text!r}: expected four finite numbers x,y,z,yaw_deg")
    return vals[0], vals[1], vals[2], math.radians(vals[3])
