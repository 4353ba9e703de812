"""The paper's APF reference action and the two training rewards (vectorised).

Attractive mode (every obstacle more than ``influence`` away)::

    v_x* = clip(cos(theta), 0, 1);  omega* = clip(theta * 3/pi, -1, 1);  v_z* = clip(2 (z_goal - z), -1, 1)

Repulsive mode (closest return within ``influence`` at bearing ``theta_obs``)::

    v_x* = -0.5 cos(theta_obs)
    omega* = 0.5 + theta_obs/pi   for -pi/2 < theta_obs < 0
           = -0.5 + theta_obs/pi  for 0 < theta_obs < pi/2
           = 0                    at +-pi/2, and behind (|theta_obs| >= pi/2)
    v_z* as in attractive mode

Obstacles behind the UAV (outside +-pi/2), which the paper leaves open: the same
``v_x* = -0.5 cos(theta_obs)`` (now positive: move forward, away from it) and no turn, so a
wall behind never makes the UAV turn round towards it. An obstacle dead ahead
(``theta_obs = 0``) takes the ``0 < theta_obs`` branch (turn right) deterministically.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsar.guidance_io import sector_bearings

INFLUENCE = 1.0
"""Repulsive-mode distance, metres (the paper's 1 m)."""
GOAL_REWARD = 2.0
COLLISION_REWARD = -2.0


def reference_action(
    theta: ArrayLike, z: ArrayLike, z_goal: ArrayLike, scan_m: ArrayLike, influence: float = INFLUENCE
) -> NDArray[np.float64]:
    """APF reference action ``a* = [v_x*, omega*, v_z*]``, shape ``(..., 3)``.

    Args:
        theta: heading error to the goal, radians (CCW positive).
        z: current altitude; z_goal: goal altitude (metres).
        scan_m: ``(..., 72)`` planar scan, min range per sector in metres.
        influence: repulsive-mode distance.
    """
    theta = np.asarray(theta, dtype=np.float64)
    scan = np.asarray(scan_m, dtype=np.float64)
    vz = np.clip(2.0 * (np.asarray(z_goal, float) - np.asarray(z, float)), -1.0, 1.0)
    vx_att = np.clip(np.cos(theta), 0.0, 1.0)
    om_att = np.clip(theta * 3.0 / math.pi, -1.0, 1.0)

    closest = np.argmin(np.where(np.isfinite(scan), scan, np.inf), axis=-1)
    d_min = np.take_along_axis(scan, closest[..., None], axis=-1)[..., 0]
    th_obs = sector_bearings()[closest]
    vx_rep = -0.5 * np.cos(th_obs)
    om_rep = np.where(
        (th_obs > -math.pi / 2) & (th_obs < 0.0),
        0.5 + th_obs / math.pi,
        np.where((th_obs >= 0.0) & (th_obs < math.pi / 2), -0.5 + th_obs / math.pi, 0.0),
    )
    repulsive = d_min < influence
    vx = np.where(repulsive, vx_rep, vx_att)
    om = np.where(repulsive, om_rep, om_att)
    return np.stack([vx, om, np.broadcast_to(vz, vx.shape)], axis=-1)


def apf_reward(action: ArrayLike, reference: ArrayLike) -> NDArray[np.float64]:
    """``r = clip(1 - sum_i (a_i - a*_i)^2, -1.5, 1)`` per step, shape ``(...,)``."""
    diff = np.asarray(action, float) - np.asarray(reference, float)
    return np.clip(1.0 - np.sum(diff * diff, axis=-1), -1.5, 1.0)


def distance_reward(prev_range: ArrayLike, new_range: ArrayLike, max_step: float) -> NDArray[np.float64]:
    """Progress toward the goal this step, normalised by the most a step can make: [-1, 1]."""
    progress = (np.asarray(prev_range, float) - np.asarray(new_range, float)) / max_step
    return np.clip(progress, -1.0, 1.0)


def terminal_reward(reward: ArrayLike, reached: ArrayLike, collided: ArrayLike) -> NDArray[np.float64]:
    """Apply the terminal overrides: +2 on reaching the goal, -2 on collision."""
    r = np.where(np.asarray(reached, bool), GOAL_REWARD, np.asarray(reward, float))
    return np.where(np.asarray(collided, bool), COLLISION_REWARD, r)
