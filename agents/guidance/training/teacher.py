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
one. Returns closer than ``d_safe - 0.1`` anywhere keep the paper's full repulsion (in this
half-plane mode).

Swept path (``half_width``, issue 18; :data:`SWEPT_HALF_WIDTH` = UAV radius + 0.05 m): the
half-plane rule counts the side walls of a strip at +-85 degrees as obstacles ahead, so
between walls 0.82 m away it asks for 0.59 of full speed and its clone creeps, and in a
lined-up 1.0 m doorway it stops at the jambs. With ``half_width`` only the returns the UAV's
body would sweep flying straight on (ahead and laterally within ``half_width``) set the
repulsion's strength and direction, and the back-off is capped by the same rule applied
to the strip behind the UAV (:func:`_reverse_cap`), since that is where a back-off flies.
Nothing laterally clear of the swept path is an obstacle for an action space with no
lateral velocity.

Depth band (``depth_band``, issue 18): the planar scan cuts the world at the UAV's height,
so a crate whose top is 0.2 m under it is invisible to the scan and still within the
0.4 m sphere the simulator checks for contact (the teacher crashed on them in ``clutter``
buildings, and its clone inherited it). With ``depth_band`` the forward depth image's points
down to that far below the UAV (and up to :data:`CEILING_BAND` above), floor excluded, are
folded into the scan as the 3-D range to each point (:func:`depth_band_scan`): what the
student's depth branch sees, the teacher now avoids. Walls change nothing (their depth
points are never nearer than the scan's return in the same sector).

Clear heading and turn first (``gap_lookahead``, ``turn_first``; issue 18, traced on the
held-out ``rooms`` and ``mezzanine`` buildings): the blend seeks the goal's bearing only, so a
UAV beside a door, with a jamb between it and the goal, hovers there for good (repulsion and
attraction cancel), and one that starts facing away arcs round at ``v = cos(theta)`` and ends
up beside the door. With ``gap_lookahead`` the teacher aims for the heading nearest the
goal's whose swept path is clear for ``min(goal range, gap_lookahead)`` (:func:`gap_heading`)
and turns toward it whatever is near (a turn in place hits nothing); with ``turn_first``
it flies on at full attractive speed only within 30 degrees of its aim and not at all beyond
60 (the deployed loop turns in place too), which also ends the orbit round a goal that a
saturated yaw rate leaves. ``turn_first`` also keeps the vertical clear: no descent within
:data:`FLOOR_CLEARANCE` of the floor below (a goal beyond a mezzanine's edge is not reached
by sinking onto the slab), and no climb within :data:`CEILING_MARGIN` of an overhang the depth
camera sees (:func:`ceiling_clearance`; the climb under a slab's edge).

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
from coopsar.guidance_io import (
    ALT_ERROR_SCALE,
    DEPTH_MAX,
    GOAL_RANGE_SCALE,
    REL_HEIGHT_SCALE,
    SCAN_MAX,
    SCAN_SECTORS,
    sector_bearings,
    sectorise,
)

SLOW_RADIUS = 1.0
"""Inside this goal range the blend's forward speed is capped at ``range / SLOW_RADIUS``, metres."""
V_MIN = 0.15
"""Lowest forward-speed cap near the goal (normalised)."""
D_SAFE = 0.55
"""Centre-to-surface range at which the blend is fully repulsive, metres (radius 0.4 + 0.15)."""
UAV_RADIUS = 0.4
"""The shipped UAV's collision radius, metres (``coopsar.families.RADIUS``)."""
PATH_MARGIN = 0.05
"""Lateral margin of the swept path beyond the UAV's radius, metres."""
SWEPT_HALF_WIDTH = UAV_RADIUS + PATH_MARGIN
"""Half width of the swept path the blend's ``half_width`` takes in the issue-18 recipe, metres."""


DEPTH_BAND = UAV_RADIUS + PATH_MARGIN
"""How far below the UAV the issue-18 teacher's depth band reaches, metres: every point the
0.4 m sphere can touch flying level, and the swept path's margin (above, the band stops at
:data:`CEILING_BAND`)."""
GAP_LOOKAHEAD = 2.0
"""How far ahead the issue-18 teacher's clear heading must be clear (:func:`gap_heading`), metres."""
FLOOR_MARGIN = 0.15
"""Depth points less than this above the floor under the UAV are the floor, metres."""
CAMERA_FOV_DEG = (87.0, 58.0)
"""The forward depth camera's field of view (horizontal, vertical), as the simulator renders it."""


CEILING_BAND = UAV_RADIUS - 0.02
"""Depth points higher above the UAV than this are never hit flying level: the climb rule
(:func:`ceiling_clearance`) keeps to them, the depth band does not count them, metres."""
CEILING_REACH = 1.5
"""Depth points this near horizontally, or nearer, are the ceiling the climb rule sees, metres."""
OVERHANG_GAP = 0.3
"""A depth point above the UAV this much nearer than the scan's return in its bearing is an overhang, metres."""
CEILING_MARGIN = 0.55
"""The climb stops this far below the ceiling (radius 0.4 + 0.15), metres."""


def _depth_points(depth: NDArray, n: int, fov_deg: tuple[float, float]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Valid-pixel mask, height above the UAV and horizontal range of each pixel of a
    batch of normalised depth images, and the columns' lateral slopes."""
    d = np.asarray(depth, np.float64).reshape(n, *np.shape(depth)[-2:])
    _, h, w = d.shape
    fx = (w / 2.0) / math.tan(math.radians(fov_deg[0]) / 2.0)
    fy = (h / 2.0) / math.tan(math.radians(fov_deg[1]) / 2.0)
    lateral = (np.arange(w) + 0.5 - w / 2.0) / fx  # -y / z per column
    vertical = (np.arange(h) + 0.5 - h / 2.0) / fy  # -z / z per row
    z = d * DEPTH_MAX
    dz = -vertical[None, :, None] * z
    horiz = z * np.sqrt(1.0 + lateral**2)[None, None, :]
    return (d > 0.0) & (d < 1.0), dz, horiz, lateral


def _column_sectors(lateral: NDArray) -> NDArray[np.int64]:
    """Scan sector of each image column's bearing."""
    width = 2.0 * math.pi / SCAN_SECTORS
    return np.round(np.mod(np.arctan2(-lateral, 1.0), 2.0 * math.pi) / width).astype(np.int64) % SCAN_SECTORS


def ceiling_clearance(
    depth: NDArray, scan_m: NDArray, fov_deg: tuple[float, float] = CAMERA_FOV_DEG
) -> NDArray[np.float64]:
    """``(N,)`` height above the UAV of the lowest overhang within :data:`CEILING_REACH`, metres (inf: none).

    An overhang point is above the UAV and nearer horizontally than the scan's return in
    its bearing by more than :data:`OVERHANG_GAP`: a slab's edge or underside, not a wall
    (a wall's points above are as far as its return at the UAV's height).
    """
    n = len(scan_m)
    valid, dz, horiz, lateral = _depth_points(depth, n, fov_deg)
    wall = np.asarray(scan_m, np.float64)[:, _column_sectors(lateral)][:, None, :]  # (N, 1, W)
    above = valid & (dz > 0.05) & (horiz < CEILING_REACH) & (horiz < wall - OVERHANG_GAP)
    return np.where(above, dz, np.inf).reshape(n, -1).min(axis=1)


def depth_band_scan(
    depth: NDArray, state: NDArray, band: float, fov_deg: tuple[float, float] = CAMERA_FOV_DEG
) -> NDArray:
    """``(N, 72)`` ranges of the forward depth image's points from ``band`` below the UAV to :data:`CEILING_BAND` above.

    Each valid pixel (normalised depth in (0, 1): neither a hole nor out of range) is
    back-projected with the pinhole model of :class:`sim.sensors.depth.DepthCameraParams`;
    points in that height band and more than :data:`FLOOR_MARGIN` above the floor
    (the state's height above it) count, at their 3-D range, in the sector of their bearing.
    Sectors with no such point are ``inf``.
    """
    valid, dz, horiz, lateral = _depth_points(depth, len(state), fov_deg)
    floor = np.asarray(state, np.float64)[:, 4] * REL_HEIGHT_SCALE
    keep = valid & (dz < CEILING_BAND) & (dz > -band) & (dz > -(floor[:, None, None] - FLOOR_MARGIN))
    rng = np.where(keep, np.sqrt(horiz**2 + dz**2), np.inf)
    return sectorise(np.arctan2(-lateral, 1.0), rng.min(axis=1))  # the nearest in each column


TURN_FIRST_COS = (math.cos(math.radians(30.0)), math.cos(math.radians(60.0)))
"""With ``turn_first`` the attractive forward speed is full within 30 degrees of the heading and none beyond 60."""


FLOOR_CLEARANCE = 0.6
"""No descent nearer the floor below than this (metres): a goal beyond a platform's edge is
not reached by sinking onto the platform."""


NARROW_REACH = (1.0, 0.8)
"""Returns ahead within this range (metres along) and beside the path within this (metres
lateral) make a passage narrow for :func:`narrow_speed`."""
NARROW_SPEED = 0.4
"""Forward speed (normalised) through a passage that leaves the swept path no margin."""


def narrow_speed(scan_m: NDArray, half_width: float) -> NDArray[np.float64]:
    """``(N,)`` forward-speed cap in narrow passages: :data:`NARROW_SPEED` when a return ahead
    is at the swept path's edge, full speed when the nearest is :data:`NARROW_REACH` aside.
    A door or aisle is taken slowly, as a pilot takes it: the clone's errors there cost
    less lateral drift per metre, and the margin is 5 cm."""
    b = sector_bearings()
    r = np.asarray(scan_m, np.float64)
    along, lateral = r * np.cos(b), np.abs(r * np.sin(b))
    near = (along > 0.0) & (along < NARROW_REACH[0]) & (lateral < NARROW_REACH[1])
    side = np.where(near, lateral, np.inf).min(axis=-1)
    f = np.clip((side - half_width) / (NARROW_REACH[1] - half_width), 0.0, 1.0)
    return NARROW_SPEED + (1.0 - NARROW_SPEED) * f


def gap_heading(
    scan_m: NDArray, theta: NDArray, goal_range: NDArray, half_width: float, lookahead: float
) -> NDArray[np.float64]:
    """The heading nearest the goal's whose swept path is clear: ``(N,)`` radians, body frame.

    The path along heading ``phi`` is the strip ``half_width`` to either side of the ray
    from the UAV; it is clear when no return lies in it nearer than ``min(goal range,
    lookahead)``. When the goal's own heading ``theta`` is clear it is kept; otherwise the
    clear sector bearing with the least turn from ``theta``; when none is clear, ``theta``.
    """
    r = np.where(np.asarray(scan_m, np.float64) < SCAN_MAX - 1e-3, scan_m, np.inf)  # (N, 72)
    b = sector_bearings()
    cand = np.concatenate([np.asarray(theta, np.float64)[:, None], np.broadcast_to(b, (len(r), len(b)))], axis=1)
    rel = b[None, None, :] - cand[:, :, None]  # (N, 1 + 72 candidates, 72 returns)
    with np.errstate(invalid="ignore"):
        along = r[:, None, :] * np.cos(rel)
        lateral = np.abs(r[:, None, :] * np.sin(rel))
    blocking = np.isfinite(along) & (along > 0.0) & (lateral < half_width)
    free = np.where(blocking, along, np.inf).min(axis=2)  # (N, 73)
    need = np.minimum(np.asarray(goal_range, np.float64), lookahead)[:, None]
    clear = free >= need
    turn = np.abs(np.arctan2(np.sin(cand - cand[:, :1]), np.cos(cand - cand[:, :1])))
    turn[:, 0] = -1.0  # the goal's own heading first
    best = np.argmin(np.where(clear, turn, np.inf), axis=1)
    return np.where(clear.any(axis=1), cand[np.arange(len(r)), best], cand[:, 0])


def _decode(scan: NDArray, state: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    s = np.asarray(state, np.float64)
    theta = np.arctan2(s[:, 1], s[:, 2])
    dz = s[:, 3] * ALT_ERROR_SCALE
    return theta, dz, np.asarray(scan, np.float64) * SCAN_MAX


def apf_teacher(obs: dict[str, NDArray]) -> NDArray[np.float64]:
    """The paper's ``a*`` reconstructed from batched normalised observations."""
    theta, dz, scan_m = _decode(obs["scan"], obs["state"])
    return reference_action(theta, np.zeros_like(dz), dz, scan_m)


REVERSE = (np.arange(72) + 36) % 72
"""Sector order seen from the tail: sector ``i`` of a reversed scan is sector ``i + 36``."""


def swept_path(scan_m: NDArray, half_width: float) -> NDArray[np.bool_]:
    """Which returns of ``(..., 72)`` ranges lie in the strip the UAV sweeps flying straight on.

    A return at bearing ``b`` and range ``d`` is in the path when it is ahead (``|b| < pi/2``)
    and its lateral offset ``|d sin b|`` is under ``half_width``: a wall beside the UAV, or a
    door jamb it is lined up to pass, is not an obstacle ahead however near it is.
    """
    b = sector_bearings()
    front = np.abs(b) < math.pi / 2
    lateral = np.abs(np.asarray(scan_m, np.float64) * np.sin(b))
    return front & (lateral < half_width)


def _reverse_cap(scan_m: NDArray, half_width: float, influence: float, d_safe: float) -> NDArray[np.float64]:
    """Most backward speed (normalised, >= 0) the swept path behind allows: the repulsion's
    back-off flies into the strip behind the UAV, so it is blended out by the nearest return
    there as the forward speed is by the one ahead (full at ``influence``, none at ``d_safe``)."""
    behind = swept_path(scan_m[..., REVERSE], half_width)[..., REVERSE]
    d_back = np.where(behind, scan_m, np.inf).min(axis=-1)
    return np.clip((d_back - d_safe) / (influence - d_safe), 0.0, 1.0)


def _keep_vertical_clearance(v_z: NDArray, obs: dict[str, NDArray]) -> NDArray[np.float64]:
    """``v_z`` with no descent within :data:`FLOOR_CLEARANCE` of the floor below and no climb
    within :data:`CEILING_MARGIN` of an overhang (:func:`ceiling_clearance`); each rule ramps
    over 0.3 m and never pushes the other way."""
    floor_h = np.asarray(obs["state"], np.float64)[:, 4] * REL_HEIGHT_SCALE
    v_z = np.maximum(v_z, -np.clip((floor_h - FLOOR_CLEARANCE) / 0.3, 0.0, 1.0))
    up = ceiling_clearance(obs["depth"], np.asarray(obs["scan"], np.float64) * SCAN_MAX)
    return np.minimum(v_z, np.clip((up - CEILING_MARGIN) / 0.3, 0.0, 1.0))


def blend_teacher(
    obs: dict[str, NDArray],
    influence: float = INFLUENCE,
    d_safe: float = D_SAFE,
    half_width: float | None = None,
    depth_band: float = 0.0,
    gap_lookahead: float = 0.0,
    turn_first: bool = False,
) -> NDArray[np.float64]:
    """Proximity-blended APF (see module docstring) on batched normalised observations.

    ``half_width``: the swept path's half width (for example :data:`SWEPT_HALF_WIDTH`); only
    returns in it count as obstacles ahead (:func:`swept_path`), and the paper's full
    repulsion for any return nearer than ``d_safe - 0.1`` is dropped (such a return is either
    in the path, where the blend is already fully repulsive, or beside or behind the UAV,
    where flying on does not close on it) and replaced by the back-off's cap
    (:func:`_reverse_cap`). ``None`` or ``<= 0``: the whole forward half-plane counts.
    ``depth_band`` (> 0, for example :data:`DEPTH_BAND`): the depth image's points down to
    this far below the UAV (and up to :data:`CEILING_BAND` above) are obstacles too
    (:func:`depth_band_scan`). ``gap_lookahead`` (> 0, with a swept path): aim for the clear
    heading nearest the goal's (:func:`gap_heading`) and turn toward it whatever is near.
    ``turn_first``: forward speed only near the aim (:data:`TURN_FIRST_COS`), floor and
    overhang clearance (:func:`_keep_vertical_clearance`), narrow passages slowly
    (:func:`narrow_speed`).
    """
    theta, dz, scan_m = _decode(obs["scan"], obs["state"])
    if depth_band > 0.0:
        scan_m = np.minimum(scan_m, depth_band_scan(obs["depth"], obs["state"], depth_band))
    goal_range = np.asarray(obs["state"], np.float64)[:, 0] * GOAL_RANGE_SCALE
    steer_gap = gap_lookahead > 0.0 and half_width is not None and half_width > 0.0
    if steer_gap:
        theta = gap_heading(scan_m, theta, goal_range, half_width, gap_lookahead)
    z0 = np.zeros_like(dz)
    far = np.full_like(scan_m, np.inf)
    attractive = reference_action(theta, z0, dz, far, influence)
    if turn_first:
        c = np.cos(theta)
        attractive[:, 0] *= np.clip((c - TURN_FIRST_COS[1]) / (TURN_FIRST_COS[0] - TURN_FIRST_COS[1]), 0.0, 1.0)
    bearings = sector_bearings()
    if half_width is not None and half_width <= 0.0:
        half_width = None
    if half_width is None:
        ahead = np.broadcast_to(np.abs(bearings) < math.pi / 2, scan_m.shape)
    else:
        ahead = swept_path(scan_m, half_width)
    fwd_scan = np.where(ahead, scan_m, np.inf)
    repulsive_fwd = reference_action(theta, z0, dz, np.minimum(fwd_scan, influence * 0.999), influence)
    d_front = fwd_scan.min(axis=1)
    w = np.clip((influence - d_front) / (influence - d_safe), 0.0, 1.0)[:, None]
    a = (1.0 - w) * attractive + w * repulsive_fwd
    if half_width is None:
        full = reference_action(theta, z0, dz, scan_m, influence)
        close = scan_m.min(axis=1) < d_safe - 0.1
        a = np.where(close[:, None], full, a)
    else:
        a[:, 0] = np.maximum(a[:, 0], -_reverse_cap(scan_m, half_width, influence, d_safe))
    a[:, 2] = attractive[:, 2]
    if turn_first:
        a[:, 2] = _keep_vertical_clearance(a[:, 2], obs)
        if half_width is not None:
            a[:, 0] = np.minimum(a[:, 0], narrow_speed(scan_m, half_width))
    if steer_gap:
        a[:, 1] = attractive[:, 1]  # turning in place is safe: toward the clear heading, whatever is near
    a[:, 0] = np.minimum(a[:, 0], np.maximum(goal_range / SLOW_RADIUS, V_MIN))
    return np.clip(a, -1.0, 1.0)


TEACHERS = {"apf": apf_teacher, "blend": blend_teacher}
