"""World ENU <-> MAVLink LOCAL_NED conversion: the one place either direction is defined.

World: x east-ish (arena +x), y north-ish (arena +y), z up, yaw CCW from +x.
MAVLink LOCAL_NED: x north, y east, z down, yaw clockwise from north.
Mapping: ned = (y_enu, x_enu, -z_enu); yaw_ned = pi/2 - yaw_enu (wrapped to [-pi, pi)).
The same mapping applies to velocities (without translation).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def world_to_body(v: ArrayLike, yaw: float) -> NDArray[np.float64]:
    """A world-frame (ENU) ``(3,)`` velocity in the body frame (FLU) of a UAV heading ``yaw``:
    the horizontal part rotated by ``-yaw``, the vertical part as it is."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * x + s * y, -s * x + c * y, z])


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """Convert ``(..., 3)`` ENU positions or velocities to NED."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """Convert ``(..., 3)`` NED positions or velocities to ENU."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def yaw_enu_to_ned(yaw: float) -> float:
    """ENU yaw (CCW from +x) to NED yaw (CW from north)."""
    return wrap_angle(math.pi / 2.0 - yaw)


def yaw_ned_to_enu(yaw: float) -> float:
    """NED yaw (CW from north) to ENU yaw (CCW from +x)."""
    return wrap_angle(math.pi / 2.0 - yaw)


def yaw_rate_enu_to_ned(rate: float) -> float:
    """A CCW yaw rate (ENU) is a negative NED yaw rate."""
    return -rate


def yaw_rate_ned_to_enu(rate: float) -> float:
    return -rate
