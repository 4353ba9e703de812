"""The delivery mission: N deliveries to K points, the final ones synchronised.

Each delivery is one task: fly to the point, land there for the point's duration, take off,
and fly back to the start (the paper's definition). The UAV lands by itself on arrival
(``on_arrival="land"``) and reports :class:`~coopsar.protocol.ActionDone`; the server then
sends the return leg.

The last ``synchronised_final`` deliveries are locked until every other delivery has been
handed out, and are taken one per UAV at distinct points where possible. Their assignments
say ``on_arrival="ready"``: as in the paper, the first UAV to arrive hovers and sends
``ready``; the server holds it until every peer holding a synchronised delivery is ready,
then commands all of them to land in one step (the same ``issued_at`` and ``sync_id``).
If a peer drops out and nobody is left to take its synchronised delivery, the ready UAVs
land without it and a ``sync_degraded`` event says so.
"""

from __future__ import annotations

from coopsar import protocol as proto
from coopsar.scenario import DeliveryMission as DeliverySpec
from gcs.mission.base import Command, MissionInputError
from gcs.mission.base import Mission as _Mission
from gcs.mission.records import AssignmentRecord, TaskRecord, UavRecord


def delivery_tasks(spec: DeliverySpec) -> list[TaskRecord]:
    """One task per delivery; the synchronised ones last, spread over distinct points."""
    jobs: list[TaskRecord] = []
    for p in spec.points:
        for c in range(p.count):
            jobs.append(
                TaskRecord(
                    id=f"{p.node}#{c + 1}",
                    node=p.node,
                    kind="delivery",
                    land_duration_s=p.land_duration_s,
                    landing_height=p.landing_height,
                )
            )
    sync: list[TaskRecord] = []
    remaining = {p.node: [j for j in jobs if j.node == p.node] for p in spec.points}
    while len(sync) < spec.synchronised_final:
        for p in reversed(spec.points):
            if len(sync) < spec.synchronised_final and remaining[p.node]:
                sync.append(remaining[p.node].pop())
    for j in sync:
        j.sync = True
    ordered = [j for j in jobs if not j.sync] + list(reversed(sync))
    for i, j in enumerate(ordered):
        j.order = i
    return ordered


class DeliveryMission(_Mission):
    """Deliveries with synchronised final landings (see the module docstring)."""

    kind = "delivery"

    def eligible(self, task: TaskRecord) -> bool:
        if not task.sync:
            return True
        return all(t.status != "pending" for t in self.tasks.values() if not t.sync)

    def on_arrival(self, task: TaskRecord) -> str:
        return "ready" if task.sync else "land"

    def _assign(self, uav_id: str, t: TaskRecord, request_id: int | None, method: str | None = None) -> list[Command]:
        was_locked = any(s.sync and s.status == "pending" and not self.eligible(s) for s in self.tasks.values())
        out = super()._assign(uav_id, t, request_id, method)
        if was_locked and not t.sync and all(self.eligible(s) for s in self.tasks.values() if s.sync):
            self._refresh_views()
            self.emit("sync_unlocked", tasks=[s.id for s in self.tasks.values() if s.sync])
            out += self._dispatch([w for w in self._waiting_online() if w != uav_id])
        return out

    def _open_delivery(self, uav_id: str, assignment_id: int, node: str, what: str) -> tuple[UavRecord, object]:
        u = self._check_uav(uav_id)
        a = self._assignment_for(uav_id, assignment_id, what)
        if a.status != "open" or a.task is None or a.kind != "delivery":
            raise MissionInputError("unexpected", f"{what}: assignment {a.id} is not an open delivery")
        if node != a.nodes[-1]:
            raise MissionInputError("unexpected", f"{what}: {node!r} is not the goal {a.nodes[-1]!r} of {a.id}")
        if node not in a.reached:
            a.reached.append(node)
            u.node = node
            self._reanchor(uav_id, node)
        return u, a

    def handle_ready(self, uav_id: str, msg: proto.Ready) -> list[Command]:
        u, a = self._open_delivery(uav_id, msg.assignment_id, msg.node, "ready")
        task = self.tasks[a.task]  # type: ignore[attr-defined]
        if not task.sync:
            raise MissionInputError("unexpected", f"ready: delivery {task.id} is not synchronised; land on arrival")
        if u.phase == "landing":
            return []
        u.phase = "ready"
        self.sync_ready.add(uav_id)
        self._save_uav(u)
        self._save_assignment(a)  # type: ignore[arg-type]
        self.emit("uav_ready", uav_id, task=task.id, node=msg.node)
        return self._try_sync(new_ready=uav_id)

    def _try_sync(self, new_ready: str | None = None) -> list[Command]:
        if not self.sync_ready:
            return []
        open_sync = [t for t in self.tasks.values() if t.sync and t.status != "done"]
        holders = {t.uav for t in open_sync if t.status == "assigned" and t.uav}
        pending = [t for t in open_sync if t.status == "pending"]
        free = [u for u, r in self.uavs.items() if r.active and u not in holders and r.phase != "finished"]
        missing = sorted(holders - self.sync_ready)
        if missing or (pending and free):
            if new_ready is None:
                return []
            waiting_for = missing or [f"a UAV for {t.id}" for t in pending]
            reason = f"holding for synchronised landing: waiting for {', '.join(waiting_for)}"
            return [(new_ready, proto.Hold(reason=reason, node=self.uavs[new_ready].node))]
        group = sorted(self.sync_ready)
        if pending:
            self.emit("sync_degraded", uavs=group, left=[t.id for t in pending], reason="no UAV left to take them")
        issued = self.clock()
        sync_id = f"{self.id}:sync:{len([e for e in self.bus.recent(10000, 'sync_land') if e.mission_id == self.id])}"
        out: list[Command] = []
        for uid in group:
            u = self.uavs[uid]
            a = self.current(uid)
            t = self.tasks[a.task] if a is not None and a.task else None
            u.phase = "landing"
            self._save_uav(u)
            out.append(
                (
                    uid,
                    proto.Land(
                        reason="synchronised delivery landing",
                        assignment_id=a.id if a else None,
                        node=u.node,
                        duration_s=t.land_duration_s if t else None,
                        landing_height=t.landing_height if t else None,
                        sync_id=sync_id,
                        issued_at=issued,
                    ),
                )
            )
        self.sync_ready.clear()
        self.emit("sync_land", uavs=group, issued_at=issued, sync_id=sync_id)
        return out

    def _arrived(self, u: UavRecord, a: AssignmentRecord) -> list[Command]:
        if a.kind != "delivery":
            return super()._arrived(u, a)
        if not self.tasks[a.task or ""].sync:
            u.phase = "landing"
        self._save_assignment(a)
        self._save_uav(u)
        return []

    def _after_drop(self) -> list[Command]:
        return self._try_sync()

    def handle_action_done(self, uav_id: str, msg: proto.ActionDone) -> list[Command]:
        u, a = self._open_delivery(uav_id, msg.assignment_id, msg.node, "action_done")
        task = self.tasks[a.task]  # type: ignore[attr-defined]
        if task.sync and u.phase != "landing":
            raise MissionInputError("unexpected", f"action_done: {task.id} is synchronised; wait for the land command")
        now = self.clock()
        self._complete_task(task, uav_id, now)
        self.emit("delivery_completed", uav_id, task=task.id, node=task.node, sync=task.sync)
        self._close(a, now)  # type: ignore[arg-type]
        home = self.final_node(uav_id)
        if u.node == home:
            u.phase = "idle"
            self._save_uav(u)
            return []
        res = self._resolve(uav_id, home, self.config.goal_dwell_s)
        ret = self._record(uav_id, None, "return", res)
        out = proto.Assignment(
            assignment_id=ret.id,
            mission_id=self.id,
            kind="return",
            task=None,
            path=proto.path_points(res.nodes, self.graph.position),
            speed=self.speeds[uav_id],
            on_arrival="none",
            start_delay_s=res.hold_s,
        )
        return self._issue(u, ret, out, res)
