"""The mission engine shared by mapping and delivery: tasks, allocation, paths, drops, lifecycle.

A :class:`Mission` is driven by the drone link: each UAV message (task request, reached
node, ready, action done) goes to a ``handle_*`` method, which returns the
:data:`Command` list to send (to that UAV or to others: a hold, a synchronised landing, a
reassignment after a drop). It does no I/O itself, so it is tested without sockets, and
the server runs it on one event loop without locks.

Every state change is written to the :class:`~gcs.store.Store` before the reply is
returned (a restart finds every acknowledged completion) and published as an
:class:`~gcs.mission.records.Event`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel

from coopsar import protocol as proto
from coopsar.costs import CostKind, CostModel, CostTable, shared_table
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.allocation.base import IDLE, AllocationState, Allocator
from gcs.conflicts import ConflictConfig, Resolution, Trajectory, Visit, resolve, timed_path
from gcs.mission.events import EventBus
from gcs.mission.planning import PlannedDispatch
from gcs.mission.records import (
    TRANSITIONS,
    AssignmentRecord,
    MissionRecord,
    MissionState,
    TaskRecord,
    UavRecord,
)
from gcs.mission.replan import Replanning
from gcs.mission.views import GraphView
from gcs.store import Store

log = logging.getLogger(__name__)

Command = tuple[str, BaseModel]
"""``(uav_id, message)``: a protocol message for the server to send to one UAV."""

PARKED_S = 1e6
"""Dwell used for a UAV that stays where it is (finished, or waiting without a task)."""


class TransitionError(ValueError):
    """A lifecycle move that is not allowed (the message says from what to what)."""


class MissionInputError(ValueError):
    """A UAV message that does not fit the mission's state; ``code`` is a protocol error code."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


@dataclass(frozen=True)
class MissionConfig:
    """Settings of a mission run.

    Attributes:
        conflicts: thresholds of conflict detection and resolution.
        goal_dwell_s: assumed hover at a mapping task node before the next assignment.
        landing_s: time a UAV is assumed to occupy its final node while landing there (it is
            on the ground, out of everyone's way, once finished).
        retry_after_s: what an ``idle`` reply tells the UAV to wait before asking again.
        speed: planning speed for every UAV; None uses each UAV's ``cruise_speed``.
        costs: the cost model (:mod:`coopsar.costs`), by name or built: ``distance`` (graph
            metres; conflict timing at the cruise speed) or ``time`` (seconds: climbs at the
            climb limit, node dwell in the allocation costs and in conflict timing).
    """

    conflicts: ConflictConfig = field(default_factory=ConflictConfig)
    goal_dwell_s: float = 2.0
    landing_s: float = 6.0
    retry_after_s: float = 1.0
    speed: float | None = None
    costs: CostKind | CostModel = "distance"


class Mission(Replanning, PlannedDispatch):
    """Base mission: subclasses say which tasks exist, which are eligible and what arrival means.

    Args:
        record: identity and lifecycle state.
        scenario: the scenario it runs on.
        graph: the scenario's waypoint graph.
        allocator: the task-allocation method (already built).
        tasks: the mission's tasks (fresh, or reloaded from the store).
        bus: where events go.
        store: where state is persisted (None: in memory only).
        clock: server clock, seconds.
        config: see :class:`MissionConfig`.
        uavs: UAV standings to resume from (default: every scenario UAV idle at its start node).
        assignments: assignments to resume from.
        start_nodes: where each UAV is when a new mission is created (a mission that
            follows another starts from where that one left the UAVs: their landing node,
            or the node nearest a UAV left hovering); a UAV not listed starts at its home node.
    """

    kind = "base"

    def __init__(
        self,
        record: MissionRecord,
        scenario: Scenario,
        graph: WaypointGraph,
        allocator: Allocator,
        tasks: list[TaskRecord],
        bus: EventBus,
        store: Store | None = None,
        clock: Callable[[], float] = time.time,
        config: MissionConfig | None = None,
        uavs: list[UavRecord] | None = None,
        assignments: list[AssignmentRecord] | None = None,
        start_nodes: dict[str, str] | None = None,
    ) -> None:
        self.record = record
        self.scenario = scenario
        self.graph = graph
        self.allocator = allocator
        self.bus = bus
        self.store = store
        self.clock = clock
        self.config = config or MissionConfig()
        self.tasks: dict[str, TaskRecord] = {t.id: t for t in sorted(tasks, key=lambda t: t.order)}
        known = {u.id: u for u in uavs or []}
        starts = {k: v for k, v in (start_nodes or {}).items() if v in graph.index}
        self.uavs: dict[str, UavRecord] = {
            u.id: known.get(u.id) or UavRecord(u.id, starts.get(u.id) or graph.home_node(u.id)) for u in scenario.uavs
        }
        self.assignments: dict[int, AssignmentRecord] = {a.id: a for a in assignments or []}
        self._next_id = max(self.assignments, default=0) + 1
        self.speeds = {u.id: self.config.speed or u.cruise_speed for u in scenario.uavs}
        c = self.config.costs
        self.costs = c if isinstance(c, CostModel) else CostModel.for_scenario(scenario, c)
        self.priority = {u.id: len(scenario.uavs) - i for i, u in enumerate(scenario.uavs)}
        self.trajectories: dict[str, Trajectory] = {}
        self.online: set[str] = set()
        self.seen: set[str] = set()
        self.views: dict[str, GraphView] = {uid: GraphView(uid) for uid in self.uavs}
        self.sync_ready: set[str] = set()
        self._init_replanning()
        self._init_planning()
        self.progress_at: dict[str, float] = {}
        """Mission clock of each UAV's last progress (assignment issued, node reached, action done)."""
        self._refresh_views()
        for a in self.open_assignments():
            u = self.uavs[a.uav]
            rest = a.nodes[a.nodes.index(a.reached[-1]) :] if a.reached else a.nodes
            self.trajectories[a.uav] = self._plan(a.uav, rest, self.clock(), self._goal_dwell_for(a))
            if u.phase == "ready":
                self.sync_ready.add(u.id)

    # ------------------------------------------------------------------ identity and views
    @property
    def id(self) -> str:
        return self.record.id

    @property
    def state(self) -> MissionState:
        return self.record.state

    def final_node(self, uav_id: str) -> str:
        """Where a UAV ends the mission: its home node unless the mission says otherwise."""
        return self.graph.home_node(uav_id)

    def eligible(self, task: TaskRecord) -> bool:
        """Whether a pending task may be handed out now (subclasses lock some)."""
        return True

    def on_arrival(self, task: TaskRecord) -> str:
        """The assignment's ``on_arrival`` for a task."""
        return "none"

    def _refresh_views(self) -> None:
        for view in self.views.values():
            for t in self.tasks.values():
                view.update(t, t.status != "pending" or self.eligible(t))

    def _touch_views(self, t: TaskRecord) -> None:
        """Update one task in every UAV's view (the common case: it was assigned or done)."""
        eligible = t.status != "pending" or self.eligible(t)
        for view in self.views.values():
            view.update(t, eligible)

    def view(self, uav_id: str) -> GraphView:
        """The server's graph view for one UAV (see :mod:`gcs.mission.views`)."""
        return self.views[uav_id]

    def open_assignments(self) -> list[AssignmentRecord]:
        return [a for a in self.assignments.values() if a.status == "open"]

    def current(self, uav_id: str) -> AssignmentRecord | None:
        """The UAV's open assignment, if any."""
        aid = self.uavs[uav_id].assignment_id
        a = self.assignments.get(aid) if aid is not None else None
        return a if a is not None and a.status == "open" else None

    def current_message(self, uav_id: str) -> proto.Assignment | proto.ReturnHome | None:
        """The protocol message of the UAV's open assignment (sent again on reconnect)."""
        a = self.current(uav_id)
        if a is None:
            return None
        msg = proto.parse_server_message(a.message)
        return msg if isinstance(msg, proto.Assignment | proto.ReturnHome) else None

    # ------------------------------------------------------------------ persistence and events
    def emit(self, kind: str, uav_id: str | None = None, /, **data: object) -> None:
        self.bus.publish(kind, self.id, uav_id, **data)

    def _save_task(self, t: TaskRecord) -> None:
        if self.store is not None:
            self.store.save_task(self.id, t)

    def _save_assignment(self, a: AssignmentRecord) -> None:
        if self.store is not None:
            self.store.save_assignment(self.id, a)

    def _save_uav(self, u: UavRecord) -> None:
        if self.store is not None:
            self.store.save_uav(self.id, u)

    def persist_all(self) -> None:
        """Write the whole mission (used once at creation)."""
        if self.store is None:
            return
        self.store.save_mission(self.record)
        for t in self.tasks.values():
            self._save_task(t)
        for u in self.uavs.values():
            self._save_uav(u)
        for a in self.assignments.values():
            self._save_assignment(a)

    # ------------------------------------------------------------------ lifecycle
    def _transition(self, to: MissionState, reason: str) -> None:
        frm = self.record.state
        if to not in TRANSITIONS[frm]:
            allowed = ", ".join(sorted(s.value for s in TRANSITIONS[frm])) or "none (final state)"
            raise TransitionError(f"mission {self.id} cannot go from {frm.value} to {to.value}; allowed: {allowed}")
        self.record.state = to
        self.record.updated = self.clock()
        if self.store is not None:
            self.store.save_mission(self.record)
        self.emit("mission_state", **{"from": frm.value, "to": to.value, "reason": reason})

    def start(self) -> list[Command]:
        """Draft -> running; hands first tasks to every UAV already online."""
        self._transition(MissionState.RUNNING, "started by operator")
        self.allocator.reset()
        return self._dispatch(self._waiting_online())

    def pause(self) -> list[Command]:
        """Running -> paused; every online UAV with an assignment is told to hold."""
        self._transition(MissionState.PAUSED, "paused by operator")
        return [
            (u, proto.Hold(reason="mission paused by operator", assignment_id=self.uavs[u].assignment_id))
            for u in sorted(self.online)
            if self.uavs[u].active and self.current(u) is not None
        ]

    def resume(self) -> list[Command]:
        """Paused -> running; held UAVs resume and waiting UAVs get tasks."""
        self._transition(MissionState.RUNNING, "resumed by operator")
        out: list[Command] = []
        for u in sorted(self.online):
            a = self.current(u)
            if self.uavs[u].active and a is not None:
                if self.uavs[u].phase == "ready":
                    continue
                out.append((u, proto.Resume(assignment_id=a.id, reason="mission resumed")))
        return out + self._dispatch(self._waiting_online())

    def abort(self, reason: str = "aborted by operator") -> list[Command]:
        """Any live state -> aborted; every online UAV gets ``abort`` and open assignments close."""
        self._transition(MissionState.ABORTED, reason)
        now = self.clock()
        for a in self.open_assignments():
            a.status, a.finished = "cancelled", now
            self._save_assignment(a)
        return [(u, proto.Abort(reason=reason)) for u in sorted(self.online)]

    def _check_complete(self) -> None:
        if self.state != MissionState.RUNNING:
            return
        if any(t.status != "done" for t in self.tasks.values()):
            return
        active = [u for u in self.uavs.values() if u.active]
        if active and all(u.phase == "finished" for u in active):
            self._transition(MissionState.COMPLETED, "all tasks done and every UAV finished")

    # ------------------------------------------------------------------ link state
    def set_online(self, uav_id: str, online: bool) -> None:
        """Track which UAVs have a live link (only those receive pushed commands)."""
        (self.online.add if online else self.online.discard)(uav_id)
        if online:
            self.seen.add(uav_id)

    def drop(self, uav_id: str, reason: str, send_home: bool = False) -> list[Command]:
        """Take a UAV out of the mission and give its unfinished task back to the others.

        Args:
            uav_id: the UAV to drop.
            reason: why (link lost past the timeout, low battery...), kept in the event.
            send_home: also send the UAV a path home (when it can still hear us).
        """
        u = self.uavs[uav_id]
        if not u.active:
            return []
        out: list[Command] = []
        now = self.clock()
        a = self.current(uav_id)
        u.active, u.phase, u.drop_reason = False, "dropped", reason
        released = []
        if a is not None:
            a.status, a.finished = "cancelled", now
            self._save_assignment(a)
        for t in self.tasks.values():
            if t.status == "assigned" and t.uav == uav_id:
                t.status, t.uav, t.assignment_id = "pending", None, None
                self._save_task(t)
                released.append(t.id)
        u.assignment_id = None
        self._save_uav(u)
        self.trajectories.pop(uav_id, None)
        self.sync_ready.discard(uav_id)
        self._refresh_views()
        self.emit("uav_dropped", uav_id, reason=reason, node=u.node)
        for tid in released:
            self.emit("task_released", uav_id, task=tid, reason=reason)
        if send_home and uav_id in self.online and u.node == self.final_node(uav_id):
            out.append((uav_id, proto.Land(reason=f"dropped from mission: {reason}", node=u.node, issued_at=now)))
        elif send_home and uav_id in self.online:
            nodes = self.graph_for(uav_id).path(u.node, self.final_node(uav_id))
            msg = proto.ReturnHome(
                assignment_id=self._take_id(),
                reason=f"dropped from mission: {reason}",
                path=proto.path_points(nodes, self.graph.position),
                speed=self.speeds[uav_id],
            )
            out.append((uav_id, msg))
        if self.state == MissionState.RUNNING:
            out += self._after_drop()
            out += self._dispatch(self._waiting_online(include_finished=bool(released)))
            self._check_complete()
        return out

    def _after_drop(self) -> list[Command]:
        """Hook for subclasses (delivery re-evaluates a pending synchronised landing)."""
        return []

    def place(self, uav_id: str, node: str) -> None:
        """Before the start: the UAV is now at ``node`` (it moved since the mission was created)."""
        u = self.uavs.get(uav_id)
        if self.state != MissionState.DRAFT or u is None or node not in self.graph.index or u.node == node:
            return
        u.node = node
        self._save_uav(u)

    def rejoin(self, uav_id: str) -> None:
        """A dropped UAV is back (it reconnected with enough battery): it may take tasks again."""
        u = self.uavs[uav_id]
        if u.active:
            return
        u.active, u.phase, u.drop_reason = True, "idle", ""
        self._save_uav(u)
        self.emit("uav_rejoined", uav_id, node=u.node)

    def _waiting_online(self, include_finished: bool = False) -> list[str]:
        phases = {"idle", "waiting"} | ({"finished", "returning"} if include_finished else set())
        return [u for u in self.uavs if u in self.online and self.uavs[u].active and self.uavs[u].phase in phases]

    # ------------------------------------------------------------------ UAV messages
    def _check_uav(self, uav_id: str) -> UavRecord:
        if uav_id not in self.uavs:
            raise MissionInputError("unknown_uav", f"UAV {uav_id!r} is not part of mission {self.id}")
        return self.uavs[uav_id]

    def handle_request(self, uav_id: str, msg: proto.TaskRequest) -> list[Command]:
        """A UAV asks for its next task."""
        u = self._check_uav(uav_id)
        rid = msg.request_id
        if self.state == MissionState.DRAFT:
            return [(uav_id, proto.Idle(request_id=rid, reason="mission not started", retry_after_s=1.0))]
        if self.state == MissionState.PAUSED:
            return [(uav_id, proto.Idle(request_id=rid, reason="mission paused", retry_after_s=1.0))]
        if self.state == MissionState.ABORTED:
            return [(uav_id, proto.Abort(reason="mission aborted"))]
        if self.state == MissionState.COMPLETED:
            return [(uav_id, proto.MissionComplete(mission_id=self.id, reason="mission completed", request_id=rid))]
        if not u.active:
            return [(uav_id, proto.Idle(request_id=rid, reason=f"dropped: {u.drop_reason}", retry_after_s=5.0))]
        again = self.current_message(uav_id)
        if again is not None:
            return [(uav_id, again.model_copy(update={"request_id": rid}))]
        if msg.node is not None:
            if msg.node not in self.graph.index:
                raise MissionInputError("invalid_message", f"unknown node {msg.node!r} in task_request")
            u.node = msg.node
        return self._dispatch([uav_id], {uav_id: rid})

    def _assignment_for(self, uav_id: str, assignment_id: int, what: str) -> AssignmentRecord:
        a = self.assignments.get(assignment_id)
        if a is None or a.uav != uav_id:
            raise MissionInputError("unexpected", f"{what}: assignment {assignment_id} is not one of {uav_id}'s")
        return a

    def handle_reached(self, uav_id: str, msg: proto.Reached) -> list[Command]:
        """A UAV reports a node of its path."""
        u = self._check_uav(uav_id)
        a = self._assignment_for(uav_id, msg.assignment_id, "reached")
        if a.status != "open":
            if msg.node in a.nodes:
                return []  # a repeat of a report already applied (e.g. after a reconnect)
            raise MissionInputError("unexpected", f"assignment {a.id} is {a.status}")
        if msg.node not in a.nodes:
            raise MissionInputError(
                "unexpected", f"node {msg.node!r} is not on assignment {a.id}'s path {' -> '.join(a.nodes)}"
            )
        if msg.node in a.reached and msg.node != a.nodes[-1]:
            return []
        if u.node != msg.node:
            u.travelled += float(np.linalg.norm(self.graph.position(u.node) - self.graph.position(msg.node)))
        u.node = msg.node
        if msg.node not in a.reached:
            a.reached.append(msg.node)
        self._reanchor(uav_id, msg.node)
        self.progress_at[uav_id] = self.clock()
        self.emit("node_reached", uav_id, node=msg.node, assignment_id=a.id, goal=msg.node == a.nodes[-1])
        if msg.node != a.nodes[-1]:
            self._save_assignment(a)
            self._save_uav(u)
            return []
        return self._arrived(u, a)

    def handle_ready(self, uav_id: str, msg: proto.Ready) -> list[Command]:
        """A UAV hovers at a synchronised goal (only delivery missions use it)."""
        self._check_uav(uav_id)
        raise MissionInputError("unexpected", f"{self.kind} missions have no synchronised actions")

    def handle_action_done(self, uav_id: str, msg: proto.ActionDone) -> list[Command]:
        """A UAV finished its on-arrival action (only delivery missions land at goals)."""
        self._check_uav(uav_id)
        raise MissionInputError("unexpected", f"{self.kind} missions have no on-arrival actions")

    def _arrived(self, u: UavRecord, a: AssignmentRecord) -> list[Command]:
        """The goal of ``a`` was reached. Base behaviour: complete tasks, finish finals."""
        now = self.clock()
        if a.kind == "final":
            self._close(a, now)
            return self._finish(u)
        if a.kind == "task" and a.task is not None:
            self._complete_task(self.tasks[a.task], u.id, now)
        self._close(a, now)
        u.phase = "idle"
        self._save_uav(u)
        self._check_complete()
        return []

    def _close(self, a: AssignmentRecord, now: float) -> None:
        a.status, a.finished = "done", now
        self._save_assignment(a)
        u = self.uavs[a.uav]
        if u.assignment_id == a.id:
            u.assignment_id = None
        self._save_uav(u)

    def _complete_task(self, t: TaskRecord, uav_id: str, now: float) -> None:
        if t.status == "done":
            return
        t.status, t.uav, t.done_at = "done", uav_id, now
        self._save_task(t)
        self._touch_views(t)
        done = sum(1 for x in self.tasks.values() if x.status == "done")
        self.emit("task_completed", uav_id, task=t.id, node=t.node, done=done, total=len(self.tasks))

    def _finish(self, u: UavRecord, request_id: int | None = None) -> list[Command]:
        """Park ``u`` at its final node and tell it the mission is over for it.

        A finished UAV keeps asking for work (each request is answered again with
        ``mission_complete``), so ``uav_finished`` is emitted only on the way into the
        phase: once per UAV per mission (the phase is stored, so also across a restart),
        not once per repeated request.
        """
        first = u.phase != "finished"
        u.phase = "finished"
        self.trajectories[u.id] = self._plan(u.id, [u.node], self.clock(), PARKED_S)
        if first:
            self._save_uav(u)
            self.emit("uav_finished", u.id, node=u.node, travelled=round(u.travelled, 3))
        self._check_complete()
        done = proto.MissionComplete(mission_id=self.id, reason="no tasks left; land and stay", request_id=request_id)
        return [(u.id, done)]

    # ------------------------------------------------------------------ allocation and paths
    def _take_id(self) -> int:
        aid = self._next_id
        self._next_id += 1
        return aid

    def _plan(self, uav_id: str, nodes: list[str], start: float, dwell: float) -> Trajectory:
        g = self.graph_for(uav_id)
        return timed_path(uav_id, nodes, g, self.speeds[uav_id], start, goal_dwell=dwell, costs=self.costs)

    @property
    def cost_table(self) -> CostTable:
        """All-pairs costs of the mission's graph under its cost model (one table for every mission on it)."""
        return shared_table(self.graph, self.costs)

    def _task_cost_dwell(self, t: TaskRecord) -> float:
        """Dwell the cost model charges on arrival at ``t`` (0 under ``distance``)."""
        if t.kind != "delivery":
            return self.costs.dwell("pass_through")
        drop = max(0.0, float(self.graph.position(t.node)[2]) - (t.landing_height or 0.0))
        kind = "sync" if t.sync else "delivery"
        return self.costs.dwell(kind, drop_m=drop, land_duration_s=t.land_duration_s)

    def _goal_dwell_for(self, a: AssignmentRecord) -> float:
        if a.kind == "final":
            return self.config.landing_s
        if a.task is not None:
            return self._task_dwell(self.tasks[a.task])
        return self.config.goal_dwell_s

    def _task_dwell(self, t: TaskRecord) -> float:
        """How long the UAV occupies a task's node (conflict timing): hover, plus the landing.

        Under the ``time`` model a delivery also descends to its landing height and climbs
        back at the climb limit.
        """
        dwell = self.config.goal_dwell_s + t.land_duration_s
        if self.costs.kind == "time" and t.kind == "delivery":
            drop = max(0.0, float(self.graph.position(t.node)[2]) - (t.landing_height or 0.0))
            dwell += 2.0 * drop / self.costs.climb_speed
        return dwell

    def _reanchor(self, uav_id: str, node: str) -> None:
        """Shift the UAV's predicted trajectory so that it is at ``node`` now."""
        traj = self.trajectories.get(uav_id)
        if traj is None or node not in traj.nodes:
            return
        i = traj.nodes.index(node)
        shift = self.clock() - traj.visits[i].arrive
        visits = tuple(Visit(v.node, v.position, v.arrive + shift, v.leave + shift) for v in traj.visits[i:])
        self.trajectories[uav_id] = Trajectory(uav_id, visits, traj.priority)

    def _obstacles(self, uav_id: str, now: float) -> list[Trajectory]:
        out = []
        for other, rec in self.uavs.items():
            if other == uav_id or not rec.active or rec.phase == "finished":
                continue
            traj = self.trajectories.get(other)
            if traj is None or traj.end < now:
                traj = self._plan(other, [rec.node], now, self.config.goal_dwell_s)
            out.append(traj)
        return out

    def _planning_rows(self, tasks: list[TaskRecord], asking: set[str]) -> list[str]:
        """The UAVs the allocator plans with: active ones that asked now or have been online in this mission.

        A UAV of the scenario that never connected (a one-UAV flight of a two-UAV building)
        must not be planned for: the allocator would keep tasks for it until the link
        timeout drops it. A UAV holding a task or an assignment stays, online or not
        (after a server restart, before it reconnects), so its task is never handed out twice.
        """
        holding = {t.uav for t in tasks if t.status == "assigned" and t.uav}
        return [
            u
            for u, r in self.uavs.items()
            if r.active and (u in self.seen or u in asking or u in holding or self.current(u) is not None)
        ]

    def _allocation_state(self, needs: Iterable[str]) -> tuple[AllocationState, list[str], list[TaskRecord]]:
        tasks = list(self.tasks.values())
        need = set(needs)
        rows = self._planning_rows(tasks, need)
        uav_nodes = []
        for u in rows:
            a = self.current(u)
            uav_nodes.append(self.graph.index[a.nodes[-1] if a is not None else self.uavs[u].node])
        row_of = {u: i for i, u in enumerate(rows)}
        # Not plannable: done, locked (``eligible``), or behind edges blocked for every active UAV
        # (it waits for an operator to clear the mark; planning it sent each asking UAV's
        # request into a new plan round that nobody could fly, every second).
        visited = np.array(
            [
                t.status == "done" or (t.status == "pending" and not (self.eligible(t) and self._reachable_by_any(t)))
                for t in tasks
            ]
        )
        held = np.array(
            [row_of.get(t.uav, IDLE) if t.status == "assigned" and t.uav else IDLE for t in tasks], dtype=np.int64
        )
        task_nodes = [self.graph.index[t.node] for t in tasks]
        if self.costs.kind == "distance":
            dist = self.graph.dist[np.ix_(uav_nodes + task_nodes, uav_nodes + task_nodes)]
            offsets = np.array([self.uavs[u].travelled for u in rows])
        else:
            dwell = [self._task_cost_dwell(t) for t in tasks]
            dist = self.cost_table.matrix(uav_nodes, task_nodes, dwell)
            offsets = np.array([self._busy_for(u) for u in rows])
        state = AllocationState(
            dist,
            visited.astype(bool),
            held,
            np.array([u in need for u in rows], dtype=bool),
            offsets,
            tuple(rows),
            tuple(t.id for t in tasks),
        )
        return state, rows, tasks

    def _grounded(self, uav_id: str) -> bool:
        """Whether the UAV is on the ground: it has flown nothing in this mission yet, or it
        has finished (landed at its final node). Agents take off on their first assignment
        and land when they finish, so the mission's own records tell it without telemetry."""
        if self.uavs[uav_id].phase == "finished":
            return True
        return not any(a.uav == uav_id for a in self.assignments.values())

    def _busy_for(self, uav_id: str) -> float:
        """Time-model offset of a UAV: seconds until it is free at the node it flies to.

        Every UAV has flown since the mission started, so the time already flown is the same
        for all and drops out of the min-max; what differs is how long each is still busy:
        the rest of its leg (its predicted trajectory) plus the cost model's dwell there. A
        UAV still on the ground (:meth:`_grounded`) owes its take-off
        (:meth:`~coopsar.costs.CostModel.start_dwell`) instead.
        """
        a = self.current(uav_id)
        traj = self.trajectories.get(uav_id)
        if a is None or traj is None:
            return self.costs.start_dwell(grounded=self._grounded(uav_id))
        rest = max(0.0, traj.arrival - self.clock())
        if a.task is not None and a.task in self.tasks:
            rest += self._task_cost_dwell(self.tasks[a.task])
        return rest

    def _allocate(self, state: AllocationState) -> tuple[np.ndarray, list[str | None]]:
        """The allocator's choice for ``state`` (blocking) and the method behind each row's task."""
        methods: list[str | None] = [None] * state.n_uavs
        decide = getattr(self.allocator, "decide", None)
        try:
            if decide is not None:
                res = decide(state)
                out = np.asarray(res.assignment, dtype=np.int64).reshape(-1)
                methods = list(res.methods) + [None] * max(0, state.n_uavs - len(res.methods))
            else:
                out = np.asarray(self.allocator.allocate(state), dtype=np.int64).reshape(-1)
                methods = [self.record.allocator] * state.n_uavs
        except Exception as exc:
            log.exception("allocator %s failed", self.record.allocator)
            self.emit("allocator_error", error=f"{type(exc).__name__}: {exc}")
            out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        self._publish_allocator_events()
        return self._checked_choice(state, out, methods), methods

    def _publish_allocator_events(self) -> None:
        """Publish what the allocator recorded (``planner_fallback`` and the like)."""
        drain = getattr(self.allocator, "drain_events", None)
        for ev in drain() if drain is not None else ():
            details = {k: v for k, v in ev.items() if k != "kind"}
            self.emit(str(ev.get("kind", "planner_fallback")), **details)

    def _checked_choice(self, state: AllocationState, out: np.ndarray, methods: list[str | None]) -> np.ndarray:
        """Keep the allocator honest: asking rows only, available tasks, no task twice.

        A bad entry is replaced by the nearest free task (``methods`` says ``override:invalid``)
        and reported as ``allocator_error``.
        """
        if out.shape != (state.n_uavs,):
            self.emit("allocator_error", error=f"allocator returned shape {out.shape}, expected ({state.n_uavs},)")
            out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        avail = state.available()
        used: set[int] = set()
        cost = state.uav_to_task()
        for i in range(state.n_uavs):
            k = int(out[i])
            if not state.needs[i]:
                out[i] = IDLE
                continue
            if k == IDLE:
                continue
            if not 0 <= k < state.n_tasks or not avail[k] or k in used:
                self.emit("allocator_error", error=f"allocator gave {state.uav_ids[i]} unavailable task index {k}")
                free = [j for j in range(state.n_tasks) if avail[j] and j not in used]
                k = min(free, key=lambda j: cost[i, j]) if free else IDLE
                out[i] = k
                methods[i] = "override:invalid"
            if k != IDLE:
                used.add(k)
        return out

    def _dispatch(self, uav_ids: list[str], request_ids: dict[str, int] | None = None) -> list[Command]:
        """Allocate tasks to the listed UAVs (those without an open assignment).

        With an anytime allocator and planning hooks attached (the server), the plan is made
        off the event loop (:meth:`~gcs.mission.planning.PlannedDispatch._dispatch_planned`);
        otherwise the allocator is called here.
        """
        if self.state != MissionState.RUNNING:
            return []
        rid = request_ids or {}
        want = [u for u in uav_ids if self.uavs[u].active and self.current(u) is None]
        if not want:
            return []
        if self._planning_allocator() is not None:
            return self._dispatch_planned(want, rid)
        state, rows, tasks = self._allocation_state(want)
        if state.available().any():
            choice, methods = self._allocate(state)
        else:
            choice, methods = np.full(len(rows), IDLE, dtype=np.int64), [None] * len(rows)
        return self._hand_out_choice(state, rows, tasks, choice, methods, want, rid)

    def _hand_out_choice(
        self,
        state: AllocationState,
        rows: list[str],
        tasks: list[TaskRecord],
        choice: np.ndarray,
        methods: list[str | None],
        want: list[str],
        rid: dict[str, int],
    ) -> list[Command]:
        """Turn a checked choice into assignments (or idles) for the asking UAVs ``want``."""
        before = choice.copy()
        choice = self._reachable_choice(state, rows, tasks, choice)
        out: list[Command] = []
        assigns: list[tuple[str, TaskRecord, int | None, str | None]] = []
        for i, u in enumerate(rows):
            if u not in want:
                continue
            k = int(choice[i])
            if k == IDLE:
                out += self._no_task(u, rid.get(u), bool(state.available().any()))
            else:
                method = methods[i] if k == int(before[i]) else "override:nearest"
                assigns.append((u, tasks[k], rid.get(u), method or self.record.allocator))
        if self._stage_assignments(assigns):  # the server: the rest follow over later loop steps
            assigns = assigns[:1]
        for u, t, r, method in assigns:
            out += self._assign(u, t, r, method)
        return out

    def _no_task(self, uav_id: str, request_id: int | None, available: bool) -> list[Command]:
        u = self.uavs[uav_id]
        pending = any(t.status == "pending" for t in self.tasks.values())
        if available or pending:
            if u.phase != "waiting":
                u.phase = "waiting"
                self._save_uav(u)
                self.emit("uav_waiting", uav_id, node=u.node)
            reason = "no task for you now" if available else "remaining tasks are not yet available"
            return [(uav_id, proto.Idle(request_id=request_id, reason=reason, retry_after_s=self.config.retry_after_s))]
        return self._go_final(u, request_id)

    def _go_final(self, u: UavRecord, request_id: int | None) -> list[Command]:
        target = self.final_node(u.id)
        if u.node == target:
            return self._finish(u, request_id)
        g = self.graph_for(u.id)
        if not np.isfinite(g.dist[g.index[u.node], g.index[target]]):
            if u.phase != "waiting":
                u.phase = "waiting"
                self._save_uav(u)
                why = f"{u.id}'s final node is cut off by blocked edges"
                self.emit("task_unreachable", u.id, node=target, reason=why)
            reason = f"final node {target} unreachable (blocked edges)"
            return [(u.id, proto.Idle(request_id=request_id, reason=reason, retry_after_s=self.config.retry_after_s))]
        res = self._resolve(u.id, target, self.config.landing_s)
        a = self._record(u.id, None, "final", res)
        msg = proto.ReturnHome(
            assignment_id=a.id,
            request_id=request_id,
            reason="all tasks are visited or taken",
            path=proto.path_points(res.nodes, self.graph.position),
            speed=self.speeds[u.id],
        )
        return self._issue(u, a, msg, res)

    def _preferred_path(self, uav_id: str, goal: str) -> list[str] | None:
        """Under the ``time`` model, the cheapest path in time (None: the shortest in metres).

        Only on the mission's own graph: with edges blocked for the UAV's class the metre
        paths of its reduced graph are used.
        """
        if self.costs.kind != "time" or self.graph_for(uav_id) is not self.graph:
            return None
        start = self.uavs[uav_id].node
        if not np.isfinite(self.cost_table.between(start, goal)):
            return None
        return self.cost_table.path(start, goal)

    def _resolve(self, uav_id: str, goal: str, dwell: float) -> Resolution:
        now = self.clock()
        res = resolve(
            uav_id,
            self.uavs[uav_id].node,
            goal,
            self.graph_for(uav_id),
            self.speeds[uav_id],
            now,
            self._obstacles(uav_id, now),
            self.config.conflicts,
            goal_dwell=dwell,
            priority=self.priority[uav_id],
            costs=self.costs,
            preferred=self._preferred_path(uav_id, goal),
        )
        for c in res.found:
            self.emit(
                "conflict_detected",
                uav_id,
                conflict=c.kind,
                other=c.uav_b,
                where=c.where,
                t=round(c.time, 2),
                distance=round(c.distance, 3),
                goal=goal,
            )
        if res.found and res.resolved:
            how = "reroute" if res.rerouted else "hold"
            if res.rerouted and res.hold_s > 0:
                how = "reroute+hold"
            self.emit("conflict_resolved", uav_id, how=how, hold_s=res.hold_s, path=res.nodes, conflicts=len(res.found))
        elif not res.resolved:
            self.emit(
                "conflict_unresolved",
                uav_id,
                remaining=[c.describe() for c in res.remaining],
                hold_s=res.hold_s,
                path=res.nodes,
            )
        return res

    def _record(self, uav_id: str, task: str | None, kind: str, res: Resolution) -> AssignmentRecord:
        return AssignmentRecord(
            id=self._take_id(),
            uav=uav_id,
            task=task,
            kind=kind,
            nodes=list(res.nodes),
            created=self.clock(),
            hold_s=res.hold_s,
            rerouted=res.rerouted,
        )

    def _issue(self, u: UavRecord, a: AssignmentRecord, msg: BaseModel, res: Resolution) -> list[Command]:
        a.message = proto.encode(msg)
        self.assignments[a.id] = a
        u.assignment_id = a.id
        u.phase = "returning" if a.kind in {"final", "return"} else "assigned"
        self.trajectories[u.id] = res.trajectory
        self.progress_at[u.id] = self.clock()
        self._save_assignment(a)
        self._save_uav(u)
        self.emit(
            "assignment",
            u.id,
            assignment_id=a.id,
            kind=a.kind,
            task=a.task,
            path=a.nodes,
            hold_s=a.hold_s,
            rerouted=a.rerouted,
            eta=round(res.trajectory.arrival, 2),
            method=a.method,
        )
        return [(u.id, msg)]

    def _assign(self, uav_id: str, t: TaskRecord, request_id: int | None, method: str | None = None) -> list[Command]:
        """Send ``t`` to the UAV; ``method`` is what chose it (``exact``, ``greedy``, ``override:nearest``...)."""
        u = self.uavs[uav_id]
        res = self._resolve(uav_id, t.node, self._task_dwell(t))
        a = self._record(uav_id, t.id, "delivery" if t.kind == "delivery" else "task", res)
        a.method = method
        on_arrival = self.on_arrival(t)
        msg = proto.Assignment(
            assignment_id=a.id,
            mission_id=self.id,
            request_id=request_id,
            kind=a.kind,  # type: ignore[arg-type]
            task=t.id,
            path=proto.path_points(res.nodes, self.graph.position),
            speed=self.speeds[uav_id],
            on_arrival=on_arrival,  # type: ignore[arg-type]
            land_duration_s=t.land_duration_s,
            landing_height=t.landing_height,
            start_delay_s=res.hold_s,
        )
        t.status, t.uav, t.assignment_id = "assigned", uav_id, a.id
        self._save_task(t)
        self._touch_views(t)
        self.emit("task_assigned", uav_id, task=t.id, node=t.node, assignment_id=a.id, method=method)
        return self._issue(u, a, msg, res)

    # ------------------------------------------------------------------ reporting
    def snapshot(self) -> dict[str, object]:
        """Live state for the API and the dashboard."""
        return {
            "id": self.id,
            "kind": self.kind,
            "name": self.record.name,
            "state": self.state.value,
            "allocator": self.record.allocator,
            "requested_allocator": self.record.requested_allocator,
            "tasks": [
                {"id": t.id, "node": t.node, "status": t.status, "uav": t.uav, "sync": t.sync}
                for t in self.tasks.values()
            ],
            "uavs": [
                {
                    "id": u.id,
                    "node": u.node,
                    "phase": u.phase,
                    "active": u.active,
                    "online": u.id in self.online,
                    "travelled": round(u.travelled, 3),
                    "assignment_id": u.assignment_id,
                    "drop_reason": u.drop_reason,
                    "method": self.method_of(u.id),
                }
                for u in self.uavs.values()
            ],
            "planning": self.plan_round is not None,
            "done": sum(1 for t in self.tasks.values() if t.status == "done"),
            "total": len(self.tasks),
        }

    def method_of(self, uav_id: str) -> str | None:
        """What chose the UAV's current task (else its last task): for the dashboard's UAV card."""
        a = self.current(uav_id)
        if a is not None and a.task is not None:
            return a.method
        given = [a for a in self.assignments.values() if a.uav == uav_id and a.task is not None]
        return given[-1].method if given else None

    def _methods_by_uav(self) -> dict[str, dict[str, int]]:
        """UAV -> method -> number of its completed task assignments that method chose."""
        out: dict[str, dict[str, int]] = {}
        for a in self.assignments.values():
            if a.task is None or a.status != "done":
                continue
            per = out.setdefault(a.uav, {})
            key = a.method or "unrecorded"
            per[key] = per.get(key, 0) + 1
        return out

    @staticmethod
    def _method_counts(by_uav: dict[str, dict[str, int]]) -> dict[str, int]:
        total: dict[str, int] = {}
        for per in by_uav.values():
            for k, v in per.items():
                total[k] = total.get(k, 0) + v
        return dict(sorted(total.items(), key=lambda kv: -kv[1]))

    def report(self) -> dict[str, object]:
        """End-of-mission (or live) report: who did what, distances, conflicts, durations."""
        events = self.store.events(self.id, limit=100000) if self.store is not None else self.bus.recent(10000)
        counts: dict[str, int] = {}
        for e in events:
            if e.mission_id == self.id:
                counts[e.kind] = counts.get(e.kind, 0) + 1
        started = [e.t for e in events if e.kind == "mission_state" and e.data.get("to") == "running"]
        ended = [e.t for e in events if e.kind == "mission_state" and e.data.get("to") in ("completed", "aborted")]
        methods = self._methods_by_uav()
        per_uav = {
            u.id: {
                "tasks_done": sorted(t.id for t in self.tasks.values() if t.status == "done" and t.uav == u.id),
                "methods": methods.get(u.id, {}),
                "travelled_m": round(u.travelled, 3),
                "phase": u.phase,
                "drop_reason": u.drop_reason,
            }
            for u in self.uavs.values()
        }
        duration = (ended[-1] if ended else self.clock()) - started[0] if started else 0.0
        done_at = [t.done_at for t in self.tasks.values() if t.status == "done" and t.done_at is not None]
        all_done = len(done_at) == len(self.tasks) and bool(started)
        return {
            **self.snapshot(),
            "per_uav": per_uav,
            "event_counts": counts,
            "methods": self._method_counts(methods),
            "cost_model": self.costs.kind,
            "conflicts_detected": counts.get("conflict_detected", 0),
            "conflicts_unresolved": counts.get("conflict_unresolved", 0),
            "duration_s": round(duration, 3) if math.isfinite(duration) else None,
            # Start to the last task done: for mapping, when the last node was scanned (the
            # map is complete; the return home and landing follow).
            "tasks_done_s": round(max(done_at) - started[0], 3) if all_done else None,
            "total_travelled_m": round(sum(u.travelled for u in self.uavs.values()), 3),
            "makespan_m": round(max((u.travelled for u in self.uavs.values()), default=0.0), 3),
        }
