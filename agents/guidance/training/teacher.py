"""Demonstration controllers for the behaviour-cloning warm start.

``apf``: the paper's APF reference action ``a*`` (:func:`coopsar.apf.reference_action`),
exactly what the APF reward scores against.

``blend``: a measured improvement for narrow spaces. The paper's repulsive mode drops the
attraction entirely inside 1 m of any obstacle, so in a passage narrower than 2 m (the
building's 1.7 m gaps, its 2 m door) ``a*`` hovers or backs off forever: flown alone it
times out there (``coopsar eval guidance`` shows it). The blend keeps the paper's two terms
but mixes them by proximity instead of switching::

    w = clip((influence - d_min) / (influence - d_safe), 0, 1)
    a = (1 - w) a_attractive + w a_repulsive        (v_z always attractive)

and considers only returns in the forward half-plane for the repulsion's strength (a wall
behind cannot be hit by a forward-flying UAV; ``a_repulsive`` for one is already "go
forward, no turn"). At 1 m it is the attractive action, at ``d_safe`` the paper's repulsive
one. Returns closer than ``d_safe - 0.1`` anywhere keep the paper's full repulsion.

Near the goal the forward speed is capped at ``range / 1 m`` (at least 0.15): the paper's
``v_x* = cos(theta)`` with a saturated yaw rate has a limit cycle, an orbit of radius
``v / omega`` round the goal that never enters a 0.3 m goal radius (seen on the climbs of the
training course); the cap shrinks the orbit into the goal, as the deployment layer's
slow-down does on the real UAV.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from coopsar.apf import INFLUENCE, reference_action
from coopsar.guidance_io import ALT_ERROR_SCALE, GOAL_RANGE_SCALE, SCAN_MAX, sector_bearings

SLOW_RADIUS = 1.0
"""Inside this goal range the blend's forward speed is capped at ``range / SLOW_RADIUS``, metres."""
V_MIN = 0.15
"""Lowest forward-speed cap near the goal (normalised)."""
D_SAFE = 0.55
"""Centre-to-surface range at which the blend is fully repulsive, metres (radius 0.4 + 0.15)."""


def _decode(scan: NDArray, state: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    s = np.asarray(state, np.float64)
    theta = np.arctan2(s[:, 1], s[:, 2])
    dz = s[:, 3] * ALT_ERROR_SCALE
    return theta, dz, np.asarray(scan, np.float64) * SCAN_MAX


def apf_teacher(obs: dict[str, NDArray]) -> NDArray[np.float64]:
    """The paper's ``a*`` reconstructed from batched normalised observations."""
    theta, dz, scan_m = _decode(obs["scan"], obs["state"])
    return reference_action(theta, np.zeros_like(dz), dz, scan_m)


def blend_teacher(obs: dict[str, NDArray], influence: float = INFLUENCE, d_safe: float = D_SAFE) -> NDArray[np.float64]:
    """Proximity-blended APF (see module docstring) on batched normalised observations."""
    theta, dz, scan_m = _decode(obs["scan"], obs["state"])
    z0 = np.zeros_like(dz)
    far = np.full_like(scan_m, np.inf)
    attractive = reference_action(theta, z0, dz, far, influence)
    bearings = sector_bearings()
    front = np.abs(bearings) < math.pi / 2
    fwd_scan = np.where(front[None, :], scan_m, np.inf)
    repulsive_fwd = reference_action(theta, z0, dz, np.minimum(fwd_scan, influence * 0.999), influence)
    d_front = fwd_scan.min(axis=1)
    w = np.clip((influence - d_front) / (influence - d_safe), 0.0, 1.0)[:, None]
    a = (1.0 - w) * attractive + w * repulsive_fwd
    full = reference_action(theta, z0, dz, scan_m, influence)
    close = scan_m.min(axis=1) < d_safe - 0.1
    a = np.where(close[:, None], full, a)
    a[:, 2] = attractive[:, 2]
    goal_range = np.asarray(obs["state"], np.float64)[:, 0] * GOAL_RANGE_SCALE
    a[:, 0] = np.minimum(a[:, 0], np.maximum(goal_range / SLOW_RADIUS, V_MIN))
    return np.clip(a, -1.0, 1.0)


TEACHERS = {"apf": apf_teacher, "blend": blend_teacher}
