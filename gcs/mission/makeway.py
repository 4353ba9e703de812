"""Making way: one UAV of a stand-off leaves the other's route, so both can go on.

Two UAVs that meet head-on in a corridor too narrow to pass cannot be untangled by
hovering (:mod:`gcs.separation` reports that as a stand-off). One of them must back out.
:func:`make_way` sends the one that yields to the nearest node, by its own planning graph,
whose legs (from where it is) keep ``clearance`` from the other and which keeps it from
every leg of the other's remaining route (the guard's passing distance: the two radii and
``pass_m``, so the other may pass the refuge without being held):

* its open assignment is cancelled and its task, if any, goes back to the pool;
* it gets a ``return``-kind assignment to that node (flown at once: it is airborne and
  hovering), on whose arrival it asks for a task again and is planned from there, with
  the other's route known to conflict detection;
* ``make_way`` (info) tells the operator where it went and why.

When no node qualifies (a dead end behind it), nothing changes and the caller keeps the
stand-off alert up: then an operator must act.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np

from coopsar import protocol as proto
from gcs.conflicts import resolve
from gcs.mission.reassign import cancel_assignment

if TYPE_CHECKING:
    from pydantic import BaseModel

    from gcs.mission.base import Mission

Command = tuple[str, "BaseModel"]


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Horizontal distance of point ``p`` to segment ``a``-``b``."""
    p, a, b = p[:2], a[:2], b[:2]
    ab = b - a
    n = float(ab @ ab)
    s = 0.0 if n < 1e-12 else min(1.0, max(0.0, float((p - a) @ ab) / n))
    return float(np.linalg.norm(p - (a + s * ab)))


def _route_of(mission: Mission, uav_id: str, position: np.ndarray) -> list[np.ndarray]:
    """The other UAV's remaining route: where it is, then the nodes it has yet to reach."""
    pts = [position]
    a = mission.current(uav_id)
    if a is not None:
        g = mission.graph
        pts += [g.position(n) for n in a.nodes[1:] if n not in a.reached and n in g.index]
    return pts


def _clear_of(p: np.ndarray, route: list[np.ndarray], clearance: float) -> bool:
    if len(route) == 1:
        return float(np.linalg.norm(p[:2] - route[0][:2])) >= clearance
    return all(_segment_distance(p, a, b) >= clearance for a, b in itertools.pairwise(route))


def refuge(
    mission: Mission,
    uav_id: str,
    position: np.ndarray,
    other: str,
    other_position: np.ndarray,
    clearance: float,
) -> list[str] | None:
    """The path from ``uav_id``'s last node to the nearest node clear of ``other``'s route.

    The way out, from where the UAV is through every leg of the path, keeps ``clearance``
    from where the other is now, so it does not fly at it; the last node also keeps it from
    every leg of the other's remaining route. None when no such node exists.
    """
    g = mission.graph_for(uav_id)
    start = mission.uavs[uav_id].node
    route = _route_of(mission, other, other_position)
    order = np.argsort(g.dist[g.index[start]])
    for k in order:
        node = g.ids[int(k)]
        if node == start or not np.isfinite(g.dist[g.index[start], k]):
            continue
        if not _clear_of(g.position(node), route, clearance):
            continue
        path = g.path(start, node)
        legs = [position, *(g.position(n) for n in path)]
        if all(_segment_distance(other_position, a, b) >= clearance for a, b in itertools.pairwise(legs)):
            return path
    return None


def make_way(
    mission: Mission,
    uav_id: str,
    position: tuple[float, float, float],
    other: str,
    other_position: tuple[float, float, float],
    clearance: float,
) -> list[Command]:
    """Send ``uav_id`` (at ``position``) out of ``other``'s way (see the module docstring); [] when it cannot."""
    here = np.asarray(position, dtype=np.float64)
    pos = np.asarray(other_position, dtype=np.float64)
    path = refuge(mission, uav_id, here, other, pos, clearance)
    if path is None:
        return []
    u = mission.uavs[uav_id]
    released = cancel_assignment(mission, uav_id, f"{uav_id} makes way for {other}")
    # timed for the others' conflict checks, not checked against them: the guard keeps this
    # leg apart from the fleet, and a time conflict here would only be a false alarm
    res = resolve(
        uav_id,
        path[0],
        path[-1],
        mission.graph_for(uav_id),
        mission.speeds[uav_id],
        mission.clock(),
        [],
        mission.config.conflicts,
        goal_dwell=0.0,
        priority=mission.priority[uav_id],
        costs=mission.costs,
        preferred=path,
    )
    a = mission._record(uav_id, None, "return", res)
    a.method = "make-way"
    msg = proto.Assignment(
        assignment_id=a.id,
        mission_id=mission.id,
        kind="return",
        task=None,
        path=proto.path_points(res.nodes, mission.graph.position),
        speed=mission.speeds[uav_id],
        on_arrival="none",
        start_delay_s=0.0,
    )
    mission._refresh_views()
    mission.emit("make_way", uav_id, other=other, node=path[-1], path=res.nodes, released=released)
    return mission._issue(u, a, msg, res)
