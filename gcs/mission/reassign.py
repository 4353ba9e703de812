"""Operator reassignment: give one task to a chosen UAV, through the same checks as the allocator.

The allocator's output is checked before it is used (the task is free, the UAV may take
it, it can reach it) and every new path goes through conflict detection and resolution.
An operator's choice gets the same treatment, *before anything changes*:

* the mission is running, the task exists and is not done, and it is available (a locked
  synchronised delivery is not);
* the UAV is in the mission, active, online, and not in the middle of a delivery landing;
* the UAV can reach the task's node on its graph (blocked edges excluded);
* conflict resolution finds a conflict-free path (a hold and/or a reroute): a path that
  stays in conflict is refused, with the conflicts.

Only then is the previous holder's assignment cancelled (it is dispatched again: another
task or home), the chosen UAV's own task, if it held one, released, and the task assigned
to the chosen UAV with the resolved path. ``task_reassigned`` records who asked and what
changed; :class:`ReassignRefused` carries the reason otherwise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gcs.conflicts import resolve
from gcs.mission.records import AssignmentRecord, MissionState

if TYPE_CHECKING:
    from gcs.mission.base import Command, Mission


class ReassignRefused(ValueError):
    """The reassignment was refused; the message says why (nothing was changed)."""


def _check(mission: Mission, task_id: str, uav_id: str) -> None:
    if mission.state != MissionState.RUNNING:
        raise ReassignRefused(f"mission {mission.id} is {mission.state.value}: tasks are reassigned while it runs")
    if task_id not in mission.tasks:
        known = ", ".join(sorted(mission.tasks)) or "none"
        raise ReassignRefused(f"mission {mission.id} has no task {task_id!r}; it has: {known}")
    t = mission.tasks[task_id]
    if t.status == "done":
        raise ReassignRefused(f"task {task_id} is already done (by {t.uav})")
    if uav_id not in mission.uavs:
        raise ReassignRefused(f"UAV {uav_id!r} is not part of mission {mission.id}")
    u = mission.uavs[uav_id]
    if not u.active:
        raise ReassignRefused(f"{uav_id} was dropped from the mission ({u.drop_reason})")
    if uav_id not in mission.online:
        raise ReassignRefused(f"{uav_id} is not connected")
    if u.phase in ("ready", "landing"):
        raise ReassignRefused(f"{uav_id} is in the middle of a delivery ({u.phase}); wait until it is done")
    if t.status == "assigned" and t.uav == uav_id:
        raise ReassignRefused(f"{uav_id} already flies task {task_id}")
    if t.status == "pending" and not mission.eligible(t):
        raise ReassignRefused(f"task {task_id} is not available yet (a synchronised delivery waits for the others)")
    g = mission.graph_for(uav_id)
    if not np.isfinite(g.dist[g.index[u.node], g.index[t.node]]):
        raise ReassignRefused(f"{uav_id} cannot reach {t.node} from {u.node} (edges blocked for its size)")


def _dry_run(mission: Mission, task_id: str, uav_id: str) -> None:
    """Conflict detection for the new path, before anything changes; refuses when unresolved."""
    t = mission.tasks[task_id]
    now = mission.clock()
    res = resolve(
        uav_id,
        mission.uavs[uav_id].node,
        t.node,
        mission.graph_for(uav_id),
        mission.speeds[uav_id],
        now,
        mission._obstacles(uav_id, now),
        mission.config.conflicts,
        goal_dwell=mission._task_dwell(t),
        priority=mission.priority[uav_id],
    )
    if not res.resolved:
        left = "; ".join(c.describe() for c in res.remaining)
        raise ReassignRefused(f"{uav_id} to {task_id}: conflict detection found no conflict-free path ({left})")


def cancel_assignment(mission: Mission, uav_id: str, reason: str) -> list[str]:
    """Cancel ``uav_id``'s open assignment; release the task it held. Returns the released task ids."""
    u = mission.uavs[uav_id]
    a: AssignmentRecord | None = mission.current(uav_id)
    released: list[str] = []
    if a is not None:
        a.status, a.finished = "cancelled", mission.clock()
        mission._save_assignment(a)
    for t in mission.tasks.values():
        if t.status == "assigned" and t.uav == uav_id:
            t.status, t.uav, t.assignment_id = "pending", None, None
            mission._save_task(t)
            released.append(t.id)
    u.assignment_id, u.phase = None, "idle"
    mission._save_uav(u)
    mission.trajectories.pop(uav_id, None)
    for tid in released:
        mission.emit("task_released", uav_id, task=tid, reason=reason)
    return released


def reassign(mission: Mission, task_id: str, uav_id: str, by: str = "operator") -> tuple[list[Command], int]:
    """Give ``task_id`` to ``uav_id`` (see the module docstring).

    Returns:
        The commands to send, and the id of the new assignment.

    Raises:
        ReassignRefused: with the reason; the mission is unchanged.
    """
    _check(mission, task_id, uav_id)
    _dry_run(mission, task_id, uav_id)
    t = mission.tasks[task_id]
    previous = t.uav if t.status == "assigned" else None
    reason = f"reassigned to {uav_id} by {by}"
    if previous is not None:
        cancel_assignment(mission, previous, reason)
    cancel_assignment(mission, uav_id, f"{uav_id} given {task_id} by {by}")
    out = mission._assign(uav_id, t, None)
    assignment_id = mission.uavs[uav_id].assignment_id or 0
    mission._refresh_views()
    mission.emit("task_reassigned", uav_id, task=task_id, previous=previous, by=by, assignment_id=assignment_id)
    others = [previous] if previous is not None and previous in mission.online else []
    out += mission._dispatch([*others, *(w for w in mission._waiting_online(True) if w not in (uav_id, *others))])
    return out, assignment_id
