"""The guidance policy's observation and action conventions, shared by sim and agents.

The training env (``sim``) and the onboard loop (``agents``) must build observations and
scale actions identically, or a policy trained in one fails in the other. Both call these
functions; nothing else defines them.

Body frame: FLU (x forward, y left, z up). Bearings are CCW from forward, radians.

Observation (one UAV):
    ``depth``  float32 ``(1, H, W)``: forward depth / ``DEPTH_MAX``; far or empty = 1,
               invalid pixel (stereo hole) = 0.
    ``scan``   float32 ``(72,)``: planar LiDAR, min range per 5-degree sector / ``SCAN_MAX``,
               clipped to [0, 1]; sector ``s`` is centred on bearing ``s * 5`` degrees.
    ``state``  float32 ``(8,)``: see :func:`state_vector`.
Action: ``[v_x, omega, v_z]`` in [-1, 1]^3, scaled by :class:`ActionScale`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEPTH_MAX = 6.0
"""Depth range used by the policy, metres (the D455 is usable to about 6 m indoors)."""
SCAN_SECTORS = 72
"""Planar scan sectors of 5 degrees (the paper's s = 0..71)."""
SCAN_MAX = 6.0
"""Scan normalisation range, metres."""
STATE_DIM = 8
GOAL_RANGE_SCALE = 10.0
ALT_ERROR_SCALE = 2.0
REL_HEIGHT_SCALE = 3.0

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class ActionScale:
    """Normalised action -> physical command.

    Attributes:
        v_x: forward speed at ``a[0] = 1``, m/s (the paper's 1 m/s maximum).
        yaw_rate: yaw rate at ``a[1] = 1``, rad/s.
        v_z: vertical speed at ``a[2] = 1``, m/s (the paper limited it to 0.3 m/s to stop
            vertical oscillation; training uses the same limit so the policy never relies
            on climb rates it will not get).
    """

    v_x: float = 1.0
    yaw_rate: float = 1.0
    v_z: float = 0.3


def scale_action(action: ArrayLike, scale: ActionScale = ActionScale()) -> NDArray[np.float64]:
    """``(..., 3)`` normalised ``[v_x, omega, v_z]`` -> m/s, rad/s, m/s (clipped to [-1, 1] first)."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return a * np.array([scale.v_x, scale.yaw_rate, scale.v_z])


def wrap(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def heading_error(position: ArrayLike, yaw: ArrayLike, goal: ArrayLike) -> NDArray[np.float64]:
    """Bearing of the goal relative to the UAV's heading (CCW positive), ``(...,)``."""
    p, g = np.asarray(position, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    d = g[..., :2] - p[..., :2]
    return wrap(np.arctan2(d[..., 1], d[..., 0]) - np.asarray(yaw))


def sector_bearings() -> NDArray[np.float64]:
    """``(72,)`` centre bearing of each scan sector, wrapped to [-pi, pi)."""
    return wrap(np.arange(SCAN_SECTORS) * (2.0 * math.pi / SCAN_SECTORS))


def sectorise(bearings: ArrayLike, ranges: ArrayLike) -> NDArray[np.float64]:
    """Minimum range per 5-degree sector from raw ``(..., K)`` returns (``inf`` if none).

    Args:
        bearings: body-frame bearing of each return, radians CCW from forward.
        ranges: range of each return, metres (``nan``/``inf`` for no return).
    """
    b, r = np.broadcast_arrays(np.asarray(bearings, float), np.asarray(ranges, float))
    width = 2.0 * math.pi / SCAN_SECTORS
    s = np.round(np.mod(b, 2.0 * math.pi) / width).astype(np.int64) % SCAN_SECTORS
    r = np.where(np.isfinite(r), r, np.inf)
    out = np.full((*r.shape[:-1], SCAN_SECTORS), np.inf)
    flat_out = out.reshape(-1, SCAN_SECTORS)
    flat_s, flat_r = s.reshape(-1, s.shape[-1]), r.reshape(-1, r.shape[-1])
    for row in range(flat_out.shape[0]):
        np.minimum.at(flat_out[row], flat_s[row], flat_r[row])
    return out


def normalise_scan(sectors_m: ArrayLike) -> F32:
    """Sector ranges in metres -> policy input in [0, 1] (no return = 1)."""
    r = np.asarray(sectors_m, dtype=np.float64)
    r = np.where(np.isfinite(r), r, SCAN_MAX)
    return np.clip(r / SCAN_MAX, 0.0, 1.0).astype(np.float32)


def normalise_depth(depth_m: ArrayLike) -> F32:
    """Depth image in metres (``nan`` = invalid pixel, ``inf`` = nothing in range) -> [0, 1]."""
    d = np.asarray(depth_m, dtype=np.float64)
    out = np.where(np.isnan(d), 0.0, np.clip(d / DEPTH_MAX, 0.0, 1.0))
    return out.astype(np.float32)


def state_vector(
    position: ArrayLike, yaw: ArrayLike, goal: ArrayLike, floor_z: ArrayLike, prev_action: ArrayLike
) -> F32:
    """The positional state ``(..., 8)``.

    Components: goal range (horizontal, / 10 m, clipped to 1), sin and cos of the goal
    bearing, altitude error ``(z_goal - z) / 2 m`` clipped to [-1, 1], height above the
    floor below ``/ 3 m`` clipped to [0, 1], and the previous ``v_x, omega, v_z`` actions.
    ``position[..., 2]`` must be the drift-free altitude (the altitude filter's onboard).
    """
    p, g = np.asarray(position, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    rng = np.linalg.norm(g[..., :2] - p[..., :2], axis=-1)
    theta = heading_error(p, yaw, g)
    alt_err = np.clip((g[..., 2] - p[..., 2]) / ALT_ERROR_SCALE, -1.0, 1.0)
    rel_h = np.clip((p[..., 2] - np.asarray(floor_z)) / REL_HEIGHT_SCALE, 0.0, 1.0)
    prev = np.asarray(prev_action, dtype=np.float64)
    cols = [np.minimum(rng / GOAL_RANGE_SCALE, 1.0), np.sin(theta), np.cos(theta), alt_err, rel_h]
    return np.concatenate([np.stack(cols, axis=-1), prev], axis=-1).astype(np.float32)
