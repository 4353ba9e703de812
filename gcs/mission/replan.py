"""Re-planning around blocked edges: the part of :class:`gcs.mission.base.Mission` issue 18 added.

A mixin of :class:`~gcs.mission.base.Mission` (it uses the mission's tasks, UAV standings,
dispatch and events): per-class planning graphs (:meth:`Replanning.graph_for`), the
``blocked`` report (:meth:`Replanning.handle_blocked`), the operator's clear
(:meth:`Replanning.clear_blocked`), a UAV's own failsafe giving up its assignment
(:meth:`Replanning.handle_abandoned`), the ``task_unreachable`` alert, and the rule that an
asking UAV with a free task it can reach always gets one (:meth:`Replanning._reachable_choice`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from gcs.allocation.base import IDLE, AllocationState
from gcs.mission.blocked import BlockedEdges, BlockedMark, without_edges
from gcs.mission.reassign import cancel_assignment
from gcs.mission.records import AssignmentRecord, MissionState, TaskRecord

if TYPE_CHECKING:
    from gcs.mission.base import Mission

Command = tuple[str, BaseModel]

#: A busy UAV this far past its predicted arrival may be stuck: an idle UAV does not wait for it.
OVERDUE_S = 10.0


class Replanning:
    """Blocked-edge bookkeeping and re-planning (mixed into :class:`~gcs.mission.base.Mission`)."""

    blocked: BlockedEdges
    _class_graphs: dict[tuple[int, frozenset[tuple[str, str]]], WaypointGraph]
    _unreachable: set[str]

    def _init_replanning(self) -> None:
        self.blocked = BlockedEdges()
        self._class_graphs = {}
        self._unreachable = set()

    def graph_for(self: Mission, uav_id: str) -> WaypointGraph:
        """The graph a UAV is planned on: the mission's, without the edges blocked for its class."""
        removed = self.blocked.for_radius(self.scenario.uav(uav_id).radius) if len(self.blocked) else frozenset()
        if not removed:
            return self.graph
        key = (id(self.graph), removed)
        g = self._class_graphs.get(key)
        if g is None:
            if len(self._class_graphs) > 16:
                self._class_graphs.clear()
            g = self._class_graphs[key] = without_edges(self.graph, removed)
        return g

    def handle_blocked(self: Mission, uav_id: str, msg: proto.Blocked) -> list[Command]:
        """A UAV could not fly an edge of its path: mark it blocked for the UAV's class and re-plan.

        The assignment is cancelled and its task released; the UAV (at the edge's start node
        as far as planning goes: the agent flies back to it first) and every waiting UAV are
        dispatched again on graphs without the blocked edge, so the task goes by another route
        or to another UAV. A task no active UAV can reach any more raises ``task_unreachable``.

        Raises:
            MissionInputError: the assignment is not the UAV's, or the edge is not on its path.
        """
        from gcs.mission.base import MissionInputError

        self._check_uav(uav_id)
        a = self._assignment_for(uav_id, msg.assignment_id, "blocked")
        pairs = set(zip(a.nodes[:-1], a.nodes[1:], strict=True))
        if (msg.from_node, msg.to_node) not in pairs:
            raise MissionInputError(
                "unexpected",
                f"blocked: {msg.from_node}-{msg.to_node} is not an edge of assignment {a.id} ({' -> '.join(a.nodes)})",
            )
        radius = self.scenario.uav(uav_id).radius
        reason = f"{uav_id} made no progress for {msg.stalled_s:.1f} s"
        mark = self.blocked.mark(msg.from_node, msg.to_node, radius, uav_id, self.clock(), reason)
        self.emit(
            "edge_blocked",
            uav_id,
            a=mark.a,
            b=mark.b,
            radius=mark.radius,
            assignment_id=a.id,
            position=list(msg.position),
            stalled_s=msg.stalled_s,
        )
        if a.status != "open" or self.current(uav_id) is not a:
            return []  # a repeat after a reconnect: the re-plan already happened
        return self._replan_from(uav_id, a, msg.from_node, f"edge {mark.a}-{mark.b} blocked")

    def handle_abandoned(self: Mission, uav_id: str, msg: proto.Abandoned) -> list[Command]:
        """The UAV's own failsafe gave up its assignment (the link was down too long): plan it from where it is.

        ``uav_failsafe`` (a warning) tells the operator what happened and where the UAV is;
        the assignment is cancelled, its task released and the UAV (and every waiting UAV)
        dispatched again, from ``msg.node`` (or the node nearest its position).

        Raises:
            MissionInputError: the assignment is not the UAV's, or the node is unknown.
        """
        from gcs.mission.base import MissionInputError

        self._check_uav(uav_id)
        a = self._assignment_for(uav_id, msg.assignment_id, "abandoned")
        if msg.node is not None and msg.node not in self.graph.index:
            raise MissionInputError("invalid_message", f"abandoned: unknown node {msg.node!r}")
        node = msg.node if msg.node is not None else self.graph.nearest(np.asarray(msg.position))
        if a.status != "open" or self.current(uav_id) is not a:
            return []  # a repeat after a reconnect, or the server already moved on
        self.emit(
            "uav_failsafe",
            uav_id,
            assignment_id=a.id,
            task=a.task,
            reason=msg.reason,
            node=node,
            position=list(msg.position),
            landed=msg.landed,
        )
        return self._replan_from(uav_id, a, node, f"{uav_id}'s failsafe: {msg.reason}")

    def _replan_from(self: Mission, uav_id: str, a: AssignmentRecord, node: str, why: str) -> list[Command]:
        """Cancel ``a`` (the UAV's open assignment), put its task back in the pool, and dispatch
        the UAV from ``node`` (and the waiting UAVs)."""
        self.uavs[uav_id].node = node
        released = cancel_assignment(self, uav_id, why)
        self._refresh_views()
        if self.state != MissionState.RUNNING:
            return []
        others = [w for w in self._waiting_online(include_finished=bool(released)) if w != uav_id]
        out = self._dispatch([uav_id, *others])
        self._check_unreachable()
        return out

    def clear_blocked(self: Mission, a: str | None = None, b: str | None = None, reason: str = "") -> list[Command]:
        """An operator clears one blocked edge (or all): plan on it again and give waiting UAVs tasks.

        Raises:
            KeyError: that edge is not marked. ValueError: only one end given.
        """
        removed: list[BlockedMark] = self.blocked.clear(a, b)
        for m in removed:
            self.emit("edge_cleared", m.uav_id, a=m.a, b=m.b, reason=reason or "cleared by operator")
        self._unreachable.clear()
        if self.state != MissionState.RUNNING or not removed:
            return []
        pending = any(t.status == "pending" for t in self.tasks.values())
        return self._dispatch(self._waiting_online(include_finished=pending))

    def _check_unreachable(self: Mission) -> None:
        """Raise ``task_unreachable`` (critical) once for each pending task no active UAV can reach."""
        for t in self.tasks.values():
            if t.status != "pending" or t.id in self._unreachable or self._reachable_by_any(t):
                continue
            self._unreachable.add(t.id)
            self.emit(
                "task_unreachable",
                None,
                task=t.id,
                node=t.node,
                blocked=[f"{m.a}-{m.b}" for m in self.blocked.marks.values()],
                reason="every route to it crosses an edge blocked for every active UAV; clear the mark or abort",
            )

    def _reachable_by_any(self: Mission, task: TaskRecord) -> bool:
        """Whether some active UAV reaches ``task``'s node on its own graph (:meth:`graph_for`) from
        where it is or is flying to. Always true while no edge is marked blocked."""
        if not len(self.blocked):
            return True
        for uid, rec in self.uavs.items():
            if not rec.active:
                continue
            g = self.graph_for(uid)
            a = self.current(uid)
            start = a.nodes[-1] if a is not None else rec.node
            if np.isfinite(g.dist[g.index[start], g.index[task.node]]):
                return True
        return False

    def _reachable_choice(
        self: Mission, state: AllocationState, rows: list[str], tasks: list[TaskRecord], choice: np.ndarray
    ) -> np.ndarray:
        """Every asking UAV gets a task it can reach whenever a free one exists.

        The allocator plans on the mission's graph, so a task behind an edge blocked for a
        UAV's class is replaced by the nearest free task that UAV can reach. An allocator may
        also keep an asking UAV idle while free tasks wait (planning them for a UAV that is
        busy or stuck): the UAV then gets the nearest free task it can reach instead, with an
        ``allocator_override`` event, so nobody hovers with work left. Unless another UAV
        would be there sooner, after the task it was just given or the leg it is flying
        (:meth:`_sooner_elsewhere`): then the plan stands and the asking UAV waits and asks
        again. Flying across the building for a task that a UAV finishing next door would
        reach first made the demo's mapping 35% slower.
        """
        avail = state.available()
        used = {int(k) for k in choice if k != IDLE}
        for i, u in enumerate(rows):
            if not state.needs[i]:
                continue
            g = self.graph_for(u)
            here = g.index[self.uavs[u].node]
            dist = np.array([g.dist[here, g.index[t.node]] for t in tasks])
            k = int(choice[i])
            if k != IDLE and np.isfinite(dist[k]):
                continue
            free = [j for j in range(len(tasks)) if avail[j] and np.isfinite(dist[j]) and j not in used]
            if k != IDLE:
                used.discard(k)
            if not free:
                choice[i] = IDLE
                continue
            j = min(free, key=lambda j: dist[j])
            if k == IDLE and self._sooner_elsewhere(state, rows, choice, i, j):
                continue
            why = f"task {tasks[k].id} is unreachable (blocked edges)" if k != IDLE else "idle with free tasks left"
            self.emit("allocator_override", u, task=tasks[j].id, reason=why)
            choice[i] = j
            used.add(j)
        return choice

    def _sooner_elsewhere(
        self: Mission, state: AllocationState, rows: list[str], choice: np.ndarray, i: int, j: int
    ) -> bool:
        """Whether another UAV reaches task ``j`` before asking row ``i`` would, going straight there.

        Arrival times in seconds, from the state's costs (seconds under the ``time`` model,
        metres over each UAV's speed under ``distance``): a UAV given task ``k`` in this
        round flies there and then on to ``j``; a busy UAV on a leg first finishes it (the rest
        of its predicted trajectory and its dwell, :meth:`_busy_for`). A UAV overdue on its
        leg by more than :data:`OVERDUE_S` may be stuck, so it is not waited for.
        """
        cost, between = state.uav_to_task(), state.task_to_task()
        now = self.clock()

        def seconds(c: float, uav: str) -> float:
            return float(c) if self.costs.kind == "time" else float(c) / self.speeds[uav]

        mine = seconds(cost[i, j], rows[i])
        for r, v in enumerate(rows):
            if r == i or not self.uavs[v].active:
                continue
            k = int(choice[r])
            if state.needs[r]:
                theirs = seconds(cost[r, k], v) + seconds(between[k, j], v) if k != IDLE else np.inf
            else:
                traj = self.trajectories.get(v)
                if self.current(v) is None or traj is None or now > traj.arrival + OVERDUE_S:
                    continue
                theirs = self._busy_for(v) + seconds(cost[r, j], v)
            if theirs < mine:
                return True
        return False
