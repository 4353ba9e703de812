"""The server's live state and the operations routes call: one :class:`Runtime` per app.

Routes stay thin: they parse the request, call one method here, and shape the answer.
Everything runs on the app's event loop (the MAVLink receive thread only hands updates over
with ``call_soon_threadsafe``), so missions need no locks.

What the UI (``web.ui``) may use, read-only unless noted:

* ``runtime.scenario`` / ``runtime.graph`` / ``runtime.scenario_path``: the current scenario;
* ``runtime.editor``: the shared :class:`web.scene.editor.GraphEditor` (apply edits through it
  and the mission guard and graph refresh happen here);
* ``runtime.bus``: the :class:`gcs.mission.events.EventBus` (``subscribe(fn)`` gets every event);
* ``runtime.active`` and ``runtime.missions``: the missions (``snapshot()``, ``report()``,
  ``view(uav)``);
* ``runtime.uav_status()``: link, telemetry, MAVLink and mission phase per UAV;
* ``runtime.maps``: per-mission :class:`gcs.mapping.ingest.MapBuilder` (``maps.get(mission_id)``),
  a :class:`gcs.clouds.MissionClouds` backed by the durable ``runtime.scanlog``;
* ``runtime.store``: the :class:`gcs.store.Store`;
* ``runtime.settings``: the :class:`web.settings.Settings`;
* ``runtime.watch``: the :class:`web.watchdogs.Watchdogs` (alerts; ``watch.scan_overflow(uav, total)``
  reports scans lost from a bounded buffer);
* ``runtime.alert_book``: the :class:`web.alerts.AlertBook` (alerts and acknowledgements).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from coopsar import mavsign
from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario, load_scenario, parse_scenario
from gcs.clouds import MissionClouds
from gcs.mapping.ingest import MapBuilder
from gcs.mapping.mission import MissionMap, build_mission_map, load_mission_map, mission_map_dir
from gcs.mavlink_ground import GroundStation, MavlinkRejection, Vehicle
from gcs.mission import EventBus, Mission, MissionState, create_mission, restore_mission
from gcs.mission.base import Command, MissionConfig
from gcs.mission.planning import PlanHooks, loop_spawn
from gcs.mission.records import Event, MissionRecord, TelemetrySummary
from gcs.scanlog import Appended, ScanLog
from gcs.separation import SeparationConfig
from gcs.store import SqliteStore, Store
from web.scene.editor import GraphEditor
from web.scene.edits import AddNode, DeleteNode, Disconnect, EditRefused, EditResult, GraphEdit, MoveNode
from web.separation import SeparationGuard
from web.settings import Settings
from web.watchdogs import Watchdogs

log = logging.getLogger(__name__)

LIVE = (MissionState.RUNNING, MissionState.PAUSED)


class Conflict(Exception):
    """An operation the current state forbids (HTTP 409); the message says why."""


class NotFound(LookupError):
    """A named thing that does not exist (HTTP 404)."""


def locate_node(graph: WaypointGraph, position: tuple[float, float, float], hint: str | None = None) -> str:
    """The graph node a UAV at ``position`` is at: ``hint`` (its own report) within 1 m, else the nearest.

    Nearest horizontally: a landed UAV is a metre or so below the node above its pad, as far
    below it as below every other node of that floor; among nodes within 0.5 m of the
    horizontally nearest, the vertically nearest wins (a node on a platform above the pad
    against the one at the pad).
    """
    p = [float(v) for v in position]
    if hint is not None and hint in graph.index:
        q = graph.position(hint)
        if math.hypot(q[0] - p[0], q[1] - p[1]) <= 1.0:
            return hint
    pos = graph.positions
    dh = ((pos[:, 0] - p[0]) ** 2 + (pos[:, 1] - p[1]) ** 2) ** 0.5
    near = np.flatnonzero(dh <= float(dh.min()) + 0.5)
    dz = np.abs(pos[near, 2] - p[2])
    best = near[np.lexsort((dh[near], dz))[0]]  # stable: the first node among equals, as min() would
    return graph.ids[int(best)]


class MissionClock:
    """Server clock for missions: wall time, optionally sped up for simulation."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.t0 = time.time()

    def __call__(self) -> float:
        return self.t0 + (time.time() - self.t0) * self.scale


@dataclass
class Link:
    """A connected drone link: where to send, and its counters."""

    uav_id: str
    queue: asyncio.Queue[str]
    connected_at: float
    remote: str = ""
    received: int = 0
    sent: int = 0
    errors: int = 0
    scans: int = 0
    closing: bool = False
    dropped: int = 0
    """Messages not queued because the outbound queue was full (the UAV does not read)."""
    full_since: float | None = None
    close_reason: str | None = None
    overflowed: asyncio.Event = field(default_factory=asyncio.Event)
    """Set when the link stayed over its outbound bound: the link handler closes it."""


@dataclass
class UavLive:
    """Per-UAV live state kept beside the mission: telemetry and link history."""

    uav_id: str
    telemetry: proto.Telemetry | None = None
    received_at: float | None = None
    offline_since: float | None = None
    summary: TelemetrySummary | None = None
    mavlink: dict[str, Any] | None = None
    mavlink_sysid: int | None = None


@dataclass(eq=False)
class DashboardClient:
    """A live events websocket: a bounded queue (oldest dropped when the client is slow)."""

    role: str
    queue: asyncio.Queue[str] = field(default_factory=lambda: asyncio.Queue(maxsize=2000))
    dropped: int = 0

    def put(self, text: str) -> None:
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
                self.dropped += 1
        self.queue.put_nowait(text)


class Runtime:
    """Live state of one ground station.

    Args:
        settings: configuration.
        store: persistence; default a :class:`SqliteStore` at ``settings.db``.
    """

    def __init__(self, settings: Settings, store: Store | None = None) -> None:
        self.settings = settings
        self.clock = MissionClock(settings.time_scale)
        self.scenario_path = Path(settings.scenario)
        scenario = load_scenario(self.scenario_path)
        self.editor = GraphEditor(scenario, self.scenario_path, guard=self._edit_guard)
        self.editor.on_edit(self._on_edit)
        self.graph = WaypointGraph(scenario)
        self.store = store or SqliteStore(settings.db)
        self._store_failed_at = -math.inf
        if isinstance(self.store, SqliteStore):
            self.store.on_error = self._store_failed
        self.bus = EventBus(history=5000, clock=self.clock)
        self.bus.subscribe(self._persist_event)
        self.bus.subscribe(self._fan_out)
        self.bus.subscribe(self._on_mission_end)
        self.built_maps: dict[str, MissionMap] = {}
        self.map_errors: dict[str, str] = {}
        self.missions: dict[str, Mission] = {}
        self.finished: dict[str, MissionRecord] = {}
        self.active: Mission | None = None
        self.links: dict[str, Link] = {}
        self.live: dict[str, UavLive] = {u.id: UavLive(u.id) for u in scenario.uavs}
        self.scanlog = ScanLog(settings.db, settings.data_dir)
        self.maps = MissionClouds(self.scanlog)
        self.dashboards: set[DashboardClient] = set()
        self.mavlink: GroundStation | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._plan_tasks: set[asyncio.Task[None]] = set()
        self.counters = {
            "uav_messages": 0,
            "uav_errors": 0,
            "scans": 0,
            "scans_duplicate": 0,
            "scans_refused": 0,
            "commands_sent": 0,
            "link_frames_dropped": 0,
            "mavlink_rejected": 0,
        }
        self.timings: dict[str, list[float]] = {}
        self.link_reports: dict[str, proto.LinkReport] = {}
        self.held: set[str] = set()
        """UAVs an operator told to hold and has not resumed (the dashboard offers Resume)."""
        self.watch = Watchdogs(self)
        self.guard = SeparationGuard(
            self,
            SeparationConfig(margin_m=settings.separation_margin_m, horizon_s=settings.separation_horizon_s),
            mode=settings.separation_guard,
        )
        """Holds a UAV about to meet another (``web.separation``)."""
        from web.alerts import AlertBook

        self.alert_book = AlertBook(self)
        """Alerts and their acknowledgements (``web.alerts``), in memory, backed by the store."""
        self._resume_missions()
        self._restore_scans()

    # ------------------------------------------------------------------ scenario
    @property
    def scenario(self) -> Scenario:
        return self.editor.scenario

    def _scenario_id(self, scenario: Scenario) -> str:
        return self.store.add_scenario(scenario.name, scenario.model_dump(mode="json"), str(self.scenario_path))

    def _edit_guard(self, scenario: Scenario, edit: GraphEdit) -> str | None:
        """Refuse edits that touch work already started in a live mission."""
        m = self.active
        if m is None:
            return None
        busy: dict[str, str] = {}
        for a in m.open_assignments():
            for n in a.nodes:
                busy.setdefault(n, f"it is on {a.uav}'s current path (assignment {a.id})")
        for t in m.tasks.values():
            if t.status == "done":
                busy.setdefault(t.node, f"task {t.id} there is already done")
        for u in m.uavs.values():
            busy.setdefault(u.node, f"{u.id} is there")
            busy.setdefault(m.graph.home_node(u.id), f"it is {u.id}'s home node")
        touched: list[str] = []
        if isinstance(edit, MoveNode | DeleteNode):
            touched = [edit.node_id]
        elif isinstance(edit, Disconnect):
            for a in m.open_assignments():
                pairs = set(zip(a.nodes[:-1], a.nodes[1:], strict=True))
                if (edit.a, edit.b) in pairs or (edit.b, edit.a) in pairs:
                    return f"mission {m.id} is running: edge {edit.a}-{edit.b} is on {a.uav}'s current path"
        elif hasattr(edit, "node_id") and not isinstance(edit, AddNode):
            touched = [edit.node_id]  # type: ignore[attr-defined]
        for n in touched:
            if n in busy:
                return f"mission {m.id} is running: node {n} cannot change because {busy[n]}"
        return None

    def _on_edit(self, result: EditResult | None) -> None:
        """Editor listener; hops onto the event loop when an edit comes from another thread (the 3-D scene)."""
        loop = self.loop
        if loop is not None and loop.is_running():
            try:
                running = asyncio.get_running_loop()
            except RuntimeError:
                running = None
            if running is not loop:
                loop.call_soon_threadsafe(self._edit_applied, result)
                return
        self._edit_applied(result)

    def _edit_applied(self, result: EditResult | None) -> None:
        scenario = self.editor.scenario
        self.graph = WaypointGraph(scenario)
        for m in self.missions.values():
            if m.state in LIVE:
                m.scenario, m.graph = scenario, self.graph
                m.record.scenario_id = self._scenario_id(scenario)
                self.store.save_mission(m.record)
        summary = result.summary if result is not None else "undo"
        self.bus.publish(
            "graph_edited",
            self.active.id if self.active else None,
            None,
            summary=summary,
            nodes=len(scenario.graph.nodes),
        )

    def edit(self, edit: GraphEdit) -> EditResult:
        """Apply one graph edit (validated like a file load; guarded while a mission runs).

        Raises:
            EditRefused: with the reason.
        """
        return self.editor.apply(edit)

    def save_scenario(self, name: str | None) -> Path:
        """Write the current scenario to its file, or to ``name`` beside it."""
        path = self.editor.save(name)
        self.scenario_path = path
        self.bus.publish("scenario_saved", None, None, path=str(path))
        return path

    def load_scenario_file(self, name: str) -> Scenario:
        """Switch to another scenario file in the scenario folder (not while a mission is live).

        Raises:
            Conflict: a mission is live.
            NotFound: no such file.
            coopsar.scenario.ScenarioError: the file is invalid.
        """
        if self.active is not None:
            raise Conflict(f"mission {self.active.id} is {self.active.state.value}; finish or abort it first")
        folder = self.scenario_path.parent
        path = folder / Path(name).name
        if path.suffix != ".json":
            path = path.with_suffix(".json")
        try:
            found = path.exists()
        except OSError as exc:  # e.g. a name the file system cannot hold
            raise NotFound(f"no scenario file {path.name[:80]!r} in {folder} ({exc.strerror})") from None
        if not found:
            raise NotFound(f"no scenario file {path.name} in {folder}")
        scenario = load_scenario(path)
        self.editor.replace(scenario, path)
        self.scenario_path = path
        self.graph = WaypointGraph(scenario)
        self.live = {u.id: self.live.get(u.id) or UavLive(u.id) for u in scenario.uavs}
        self.bus.publish("scenario_loaded", None, None, path=str(path), name=scenario.name)
        return scenario

    def scenario_files(self) -> list[dict[str, Any]]:
        folder = self.scenario_path.parent
        return [
            {"name": p.name, "path": str(p), "current": p.resolve() == self.scenario_path.resolve()}
            for p in sorted(folder.glob("*.json"))
        ]

    # ------------------------------------------------------------------ missions
    def _resume_missions(self) -> None:
        for record in self.store.missions(LIVE):
            try:
                scenario = parse_scenario(self.store.scenario(record.scenario_id), f"mission {record.id}")
            except Exception as exc:
                log.error("cannot resume mission %s: %s", record.id, exc)
                continue
            graph = WaypointGraph(scenario)
            m = restore_mission(record, scenario, graph, self.bus, self.store, self.clock, self.mission_config())
            m.attach_planning(self._plan_hooks(m))
            self.missions[m.id] = m
            self.active = m
            self.editor.replace(scenario)
            self.graph = graph
            log.info("resumed mission %s (%s)", m.id, m.state.value)
        for record in self.store.missions():
            if record.id not in self.missions:
                self.finished[record.id] = record

    def _new_mission_id(self) -> str:
        n = len(self.store.missions()) + 1
        while f"m{n:04d}" in {m.id for m in self.store.missions()}:
            n += 1
        return f"m{n:04d}"

    def create_mission(self, spec_id: str, allocator: str | None = None) -> Mission:
        """A new draft mission for one of the scenario's missions.

        Raises:
            NotFound: no such mission in the scenario.
            ValueError: an unknown allocator.
        """
        try:
            self.scenario.mission(spec_id)
        except KeyError:
            names = ", ".join(m.id for m in self.scenario.missions) or "none"
            raise NotFound(f"scenario {self.scenario.name!r} has no mission {spec_id!r}; it has: {names}") from None
        m = create_mission(
            self.scenario,
            self.graph,
            spec_id,
            self._new_mission_id(),
            self._scenario_id(self.scenario),
            self.bus,
            self.store,
            allocator or self.settings.default_allocator,
            self.clock,
            config=self.mission_config(),
            start_nodes=self.current_nodes(),
        )
        m.attach_planning(self._plan_hooks(m))
        self.missions[m.id] = m
        return m

    def mission_config(self) -> MissionConfig:
        """Mission settings from the server's: the cost model (``cost_model``) for allocation and conflicts."""
        return MissionConfig(costs=self.settings.cost_model)

    def _plan_hooks(self, m: Mission) -> PlanHooks:
        """How mission ``m`` plans off the event loop (:mod:`gcs.mission.planning`)."""

        def deliver(fn: Callable[[], list[Command]]) -> None:
            try:
                with self.store.transaction():
                    out = fn()
            except Exception as exc:  # the mission and the links must survive a server bug
                log.exception("applying a plan to mission %s failed", m.id)
                self.bus.publish("allocator_error", m.id, None, error=f"applying the plan: {type(exc).__name__}: {exc}")
                return
            self.after_mission_message(m)
            self.send(out)

        return PlanHooks(spawn=lambda coro: loop_spawn(coro, self._plan_tasks), deliver=deliver, stage=True)

    def current_nodes(self) -> dict[str, str]:
        """Where each UAV is now, as a graph node: what a new mission plans from.

        The reported position decides (the node nearest it, the UAV's own ``node`` report
        when it is that close); without telemetry, the UAV's node at the end of the last
        mission it flew. A UAV known to neither starts at its home node.
        """
        last: dict[str, str] | None = None  # built only for a UAV whose telemetry names no node
        out: dict[str, str] = {}
        for u in self.scenario.uavs:
            live = self.live.get(u.id)
            tel = live.telemetry if live is not None else None
            if tel is not None and tel.node:
                hint: str | None = tel.node
            else:
                last = self._last_nodes() if last is None else last
                hint = last.get(u.id)
            if tel is not None:
                out[u.id] = locate_node(self.graph, tel.position, hint)
            elif hint is not None and hint in self.graph.index:
                out[u.id] = hint
        return out

    def _last_nodes(self) -> dict[str, str]:
        """Each UAV's node at the end of the last mission (not a draft) it was part of."""
        last: dict[str, str] = {}
        for m in sorted(self.missions.values(), key=lambda m: m.record.created):
            if m.state != MissionState.DRAFT:
                last.update((uid, rec.node) for uid, rec in m.uavs.items())
        return last

    def mission(self, mission_id: str) -> Mission:
        m = self.missions.get(mission_id)
        if m is None:
            raise NotFound(f"no mission {mission_id!r}")
        return m

    def any_mission(self, mission_id: str) -> Mission:
        """A live mission, or one of the store's earlier missions rebuilt read-only
        (:func:`web.history.archived_mission`) for its snapshot and report.

        Raises:
            NotFound: the store has no such mission.
        """
        if mission_id in self.missions:
            return self.missions[mission_id]
        from web.history import archived_mission

        try:
            record = self.store.mission(mission_id)
        except KeyError:
            raise NotFound(f"no mission {mission_id!r} in this database") from None
        try:
            return archived_mission(self, record)
        except ValueError as exc:
            raise Conflict(str(exc)) from None

    def reassign(self, mission_id: str, task_id: str, uav_id: str, by: str = "operator") -> dict[str, Any]:
        """Give a task to a chosen UAV through the allocator's checks and conflict detection.

        Raises:
            NotFound: no such live mission. Conflict: refused (the reason says why).
        """
        from gcs.mission.reassign import ReassignRefused, reassign

        m = self.mission(mission_id)
        previous = m.tasks[task_id].uav if task_id in m.tasks and m.tasks[task_id].status == "assigned" else None
        try:
            with self.store.transaction():
                commands, aid = reassign(m, task_id, uav_id, by)
        except ReassignRefused as exc:
            self.bus.publish("reassign_refused", m.id, uav_id, task=task_id, reason=str(exc))
            raise Conflict(str(exc)) from None
        self.send(commands)
        a = m.assignments[aid]
        return {
            "mission_id": m.id,
            "task": task_id,
            "uav": uav_id,
            "previous": previous,
            "assignment_id": aid,
            "path": list(a.nodes),
            "hold_s": a.hold_s,
        }

    def return_all(self, reason: str) -> dict[str, Any]:
        """Send every connected UAV home; a running mission is paused first so no new task goes out."""
        paused = None
        m = self.active
        if m is not None and m.state == MissionState.RUNNING:
            m.pause()  # its holds are not sent: the return_home below supersedes them
            paused = m.id
        sent, unreachable = [], []
        for u in self.scenario.uavs:
            if u.id in self.links:
                self.command_uav(u.id, "return_home", "link", reason)
                sent.append(u.id)
            else:
                unreachable.append(u.id)
        self.bus.publish("return_all", paused, None, reason=reason, sent=sent, unreachable=unreachable)
        return {"sent": sent, "unreachable": unreachable, "mission_paused": paused}

    def clear_blocked(self, mission_id: str, a: str | None, b: str | None, reason: str) -> list[dict[str, object]]:
        """Clear one blocked-edge mark of a mission (or all) and send the re-planned tasks.

        Raises:
            NotFound: no such mission, or the edge is not marked.
            ValueError: only one end of the edge given.
        """
        m = self.mission(mission_id)
        before = [mk.to_dict() for mk in m.blocked.marks.values()]
        try:
            self.send(m.clear_blocked(a, b, reason))
        except KeyError as exc:
            raise NotFound(str(exc.args[0])) from None
        left = {(mk.a, mk.b) for mk in m.blocked.marks.values()}
        return [mk for mk in before if (mk["a"], mk["b"]) not in left]

    def mission_action(self, mission_id: str, action: str) -> Mission:
        """start, pause, resume or abort a mission and send what follows to the UAVs.

        Raises:
            NotFound, Conflict: unknown mission, or another mission live / a forbidden move.
        """
        m = self.mission(mission_id)
        if action == "start":
            if self.active is not None and self.active is not m:
                raise Conflict(f"mission {self.active.id} is {self.active.state.value}; only one mission flies at once")
            for uid, link in self.links.items():
                if uid in m.uavs and not link.closing:
                    m.set_online(uid, True)
            if m.state == MissionState.DRAFT:  # UAVs may have moved since it was created
                from web.preflight import preflight

                check = preflight(self, m)
                if not check["ok"]:
                    why = "; ".join(check["problems"])
                    self.bus.publish("start_refused", m.id, None, reason=why, problems=check["problems"])
                    raise Conflict(f"cannot start mission {m.id}: {why}")
                for uid, node in self.current_nodes().items():
                    m.place(uid, node)
        from gcs.mission import TransitionError

        try:
            commands = getattr(m, action)()
        except TransitionError as exc:
            raise Conflict(str(exc)) from None
        if m.state in LIVE:
            self.active = m
        elif self.active is m:
            self.active = None
        self.send(commands)
        return m

    def after_mission_message(self, m: Mission) -> None:
        if self.active is m and m.state not in LIVE:
            self.active = None

    # ------------------------------------------------------------------ UAV link
    def send(self, commands: list[Command]) -> None:
        """Queue protocol messages to their UAVs once the writes before them are durable.

        Every command follows a mission change the store is writing (an assignment, a task
        done...), so it waits for those writes (:meth:`gcs.store.Store.when_written`): a
        crash never leaves a UAV flying an assignment the restarted server does not know.
        Commands for UAVs that are not connected (by then) are dropped.
        """
        if commands:
            self.store.when_written(lambda: self._send_now(commands))

    def reply_text(self, link: Link, text: str) -> None:
        """Queue one frame to a UAV behind the commands still waiting for the store (keeps their order)."""
        self.store.when_written(lambda: self.send_text(link, text))

    def _send_now(self, commands: list[Command]) -> None:
        for uav_id, msg in commands:
            link = self.links.get(uav_id)
            if link is None or link.closing:
                continue
            self.send_text(link, proto.encode(msg))

    def send_text(self, link: Link, text: str) -> None:
        """Queue one frame to a UAV; a link whose queue stays full is closed (it does not read).

        The queue holds at most ``settings.link_queue_max`` frames: a frame that does not fit
        is dropped and counted, and once the queue has been full for ``link_queue_grace_s``
        the link is marked for closing with a reason and a ``link_overflow`` event.
        """
        if link.queue.qsize() >= self.settings.link_queue_max:
            self._overflow(link)
            return
        link.full_since = None
        link.queue.put_nowait(text)
        link.sent += 1
        self.counters["commands_sent"] += 1

    def _overflow(self, link: Link) -> None:
        link.dropped += 1
        self.counters["link_frames_dropped"] += 1
        now = time.monotonic()
        if link.full_since is None:
            link.full_since = now
        if link.close_reason is None and now - link.full_since >= self.settings.link_queue_grace_s:
            link.close_reason = (
                f"outbound queue full ({self.settings.link_queue_max} frames unread for "
                f"{now - link.full_since:.1f} s, {link.dropped} dropped): the UAV does not read"
            )
            log.warning("closing drone link %s: %s", link.uav_id, link.close_reason)
            m = self.active
            self.bus.publish(
                "link_overflow",
                m.id if m else None,
                link.uav_id,
                reason=link.close_reason,
                dropped=link.dropped,
                severity="warning",
            )
            link.overflowed.set()

    def check_position(self, uav_id: str, position: tuple[float, float, float]) -> None:
        """Refuse a reported position outside the arena plus ``settings.arena_refuse_margin_m``.

        Raises:
            gcs.mission.MissionInputError: ``invalid_message`` naming the axis and the bound.
        """
        arena, margin = self.scenario.arena, self.settings.arena_refuse_margin_m
        for axis, (v, lo, hi) in enumerate(zip(position, arena.min, arena.max, strict=True)):
            if not lo - margin <= v <= hi + margin:
                from gcs.mission import MissionInputError

                raise MissionInputError(
                    "invalid_message",
                    f"position[{axis}]={v} is outside the arena [{lo}, {hi}] plus the {margin} m margin",
                )

    def record_timing(self, kind: str, seconds: float) -> None:
        """Handling time of one drone-link message (kept per type: count, total, max, last 1000)."""
        t = self.timings.setdefault(kind, [0, 0.0, 0.0])
        t[0] += 1
        t[1] += seconds
        t[2] = max(t[2], seconds)

    def stats(self) -> dict[str, Any]:
        """Counters and per-message-type handling times, for ``/api/stats`` and the benchmark."""
        return {
            **self.counters,
            "links": len(self.links),
            "dashboards": len(self.dashboards),
            "handling_ms": {
                k: {"count": int(n), "mean": round(tot / n * 1000, 3) if n else 0.0, "max": round(mx * 1000, 3)}
                for k, (n, tot, mx) in sorted(self.timings.items())
            },
            "queued": {u: link.queue.qsize() for u, link in self.links.items()},
        }

    def link_opened(self, link: Link) -> list[Command]:
        self.links[link.uav_id] = link
        live = self.live.setdefault(link.uav_id, UavLive(link.uav_id))
        live.offline_since = None
        out: list[Command] = []
        m = self.active
        if m is not None and link.uav_id in m.uavs:
            m.set_online(link.uav_id, True)
            battery = live.telemetry.battery if live.telemetry else 1.0
            if not m.uavs[link.uav_id].active and battery > self.settings.low_battery:
                m.rejoin(link.uav_id)
        self.bus.publish("link_up", m.id if m else None, link.uav_id, remote=link.remote)
        return out

    def link_closed(self, link: Link, reason: str) -> None:
        if self.links.get(link.uav_id) is link:
            del self.links[link.uav_id]
        live = self.live.setdefault(link.uav_id, UavLive(link.uav_id))
        live.offline_since = time.time()
        m = self.active
        if m is not None and link.uav_id in m.uavs:
            m.set_online(link.uav_id, False)
        self.bus.publish("link_down", m.id if m else None, link.uav_id, reason=reason)

    def welcome(self, uav_id: str) -> proto.Welcome:
        m = self.active
        msg = m.current_message(uav_id) if m is not None and uav_id in m.uavs else None
        return proto.Welcome(
            uav_id=uav_id,
            server_time=self.clock(),
            mission_id=m.id if m else None,
            mission_state=m.state.value if m else None,
            node=m.uavs[uav_id].node if m is not None and uav_id in m.uavs else None,
            assignment=msg if isinstance(msg, proto.Assignment) else None,
        )

    def handle_uav_message(self, uav_id: str, msg: BaseModel) -> list[Command]:
        """Route one parsed drone-link message; returns the replies and pushes.

        Raises:
            gcs.mission.MissionInputError: a message that does not fit the mission state.
        """
        self.counters["uav_messages"] += 1
        if isinstance(msg, proto.Telemetry):
            self.check_position(uav_id, msg.position)
            self.on_telemetry(uav_id, msg)
            return []
        if isinstance(msg, proto.LinkReport):
            self.on_link_report(uav_id, msg)
            return []
        if isinstance(msg, proto.Health):
            self.watch.on_health(uav_id, msg)
            return []
        if isinstance(msg, proto.Hello):
            from gcs.mission import MissionInputError

            raise MissionInputError("unexpected", "already said hello on this connection")
        m = self.active
        if m is None or uav_id not in m.uavs:
            if isinstance(msg, proto.TaskRequest):
                return [(uav_id, proto.Idle(request_id=msg.request_id, reason="no mission running", retry_after_s=2.0))]
            from gcs.mission import MissionInputError

            raise MissionInputError("no_mission", f"no mission running to take a {msg.type!r} message")
        handler: dict[type, Callable[[str, Any], list[Command]]] = {
            proto.TaskRequest: m.handle_request,
            proto.Reached: m.handle_reached,
            proto.Ready: m.handle_ready,
            proto.ActionDone: m.handle_action_done,
            proto.Blocked: m.handle_blocked,
            proto.Abandoned: m.handle_abandoned,
        }
        with self.store.transaction():
            out = handler[type(msg)](uav_id, msg)
        self.after_mission_message(m)
        return out

    def on_telemetry(self, uav_id: str, msg: proto.Telemetry) -> None:
        live = self.live.setdefault(uav_id, UavLive(uav_id))
        now = time.time()
        s = live.summary
        mission_id = self.active.id if self.active else None
        if s is None or s.mission_id != mission_id:
            s = live.summary = TelemetrySummary(uav_id, mission_id, first_t=msg.t)
        if live.telemetry is not None:
            s.distance += math.dist(live.telemetry.position, msg.position)
        s.count += 1
        s.last_t = msg.t
        s.last_position = msg.position
        s.min_battery = msg.battery if s.min_battery is None else min(s.min_battery, msg.battery)
        s.max_speed = max(s.max_speed, math.hypot(*msg.velocity))
        live.telemetry, live.received_at = msg, now
        self.watch.on_telemetry(uav_id, msg)
        self.guard.evaluate(focus=uav_id)

    def scan_key(self) -> str:
        """The mission a scan arriving now belongs to (``unassigned`` between missions)."""
        return self.active.id if self.active else "unassigned"

    def scan_builder(self) -> MapBuilder:
        return self.maps.builder(self.scan_key())

    def store_scan(self, mission_id: str, frame: proto.ScanFrame, data: bytes) -> Appended:
        """Store a scan durably, then add it to the mission's live clouds of its sensor (runs in a worker thread).

        Raises:
            gcs.scanlog.SeqConflict: a different scan already has this seq.
            OSError, sqlite3.Error: the disk refused (nothing stored, nothing to acknowledge).
        """
        done = self.scanlog.append(mission_id, frame, data, received=self.clock())
        if not done.duplicate:
            self.maps.add(mission_id, frame)  # LiDAR to the map's clouds, depth to the search's
        return done

    def _restore_scans(self) -> None:
        """Rebuild the live clouds of live missions (and of scans between missions) from disk."""
        keys = [m.id for m in self.missions.values() if m.state in LIVE] + ["unassigned"]
        for key in keys:
            if key not in self.maps:
                continue
            r = self.maps.restore(key)
            self.bus.publish(
                "scans_restored",
                None if key == "unassigned" else key,
                None,
                scans=r.scans,
                unreadable=r.unreadable,
                points=r.points,
                seconds=round(r.seconds, 3),
            )
            if r.unreadable:
                self.bus.publish(
                    "scans_unreadable",
                    None if key == "unassigned" else key,
                    None,
                    scans=r.unreadable,
                    message=f"{r.unreadable} stored scans could not be read back (corrupt segment rows skipped)",
                )

    def on_link_report(self, uav_id: str, msg: proto.LinkReport) -> None:
        """Turn an agent's loss counters into warning events (only what grew since its last report)."""
        last = self.link_reports.get(uav_id)
        if last is None or last.agent_started != msg.agent_started:
            last = proto.LinkReport(agent_started=msg.agent_started)
        self.link_reports[uav_id] = msg
        mission_id = self.active.id if self.active else None
        if msg.scans_dropped > last.scans_dropped:
            # the watchdog keeps one cumulative count per UAV, so the same loss reported
            # again by the agent's ``health`` message raises no second alert
            self.watch.scan_overflow(uav_id, msg.scans_dropped, "agent scan buffer full", dropped_seqs=msg.dropped_seqs)
        lost_msgs = msg.messages_dropped - last.messages_dropped
        if lost_msgs > 0:
            self.bus.publish(
                "link_outbox_overflow",
                mission_id,
                uav_id,
                messages_lost=lost_msgs,
                messages_lost_total=msg.messages_dropped,
                message=f"{uav_id} dropped {lost_msgs} control messages (its outbox overflowed)",
            )

    # ------------------------------------------------------------------ operator commands
    def command_uav(self, uav_id: str, command: str, via: str, reason: str) -> dict[str, Any]:
        """Send hold/resume/land/return_home/abort over the drone link and/or MAVLink.

        Raises:
            NotFound: unknown UAV. Conflict: no route to it (not connected, no MAVLink).
        """
        if uav_id not in {u.id for u in self.scenario.uavs}:
            raise NotFound(f"no UAV {uav_id!r} in scenario {self.scenario.name!r}")
        sent: dict[str, Any] = {"uav_id": uav_id, "command": command, "link": False, "mavlink": False}
        if via in ("link", "both"):
            msg = self._link_command(uav_id, command, reason)
            link = self.links.get(uav_id)
            if link is not None and msg is not None:
                self.send_text(link, proto.encode(msg))
                sent["link"] = True
        if via in ("mavlink", "both"):
            live = self.live.get(uav_id)
            mav_cmd = {"hold": "hold", "land": "land", "return_home": "rtl", "abort": "land"}.get(command)
            if self.mavlink is not None and live is not None and live.mavlink_sysid is not None and mav_cmd:
                self.mavlink.command(mav_cmd, live.mavlink_sysid)  # type: ignore[arg-type]
                sent["mavlink"] = True
        if not (sent["link"] or sent["mavlink"]):
            raise Conflict(f"{uav_id} is not reachable via {via} (link connected: {uav_id in self.links})")
        if command == "hold":
            self.held.add(uav_id)
        elif command in ("resume", "return_home", "land", "abort"):
            self.held.discard(uav_id)
        self.bus.publish(
            "operator_command",
            self.active.id if self.active else None,
            uav_id,
            command=command,
            via=via,
            reason=reason,
            link=sent["link"],
            mavlink=sent["mavlink"],
        )
        return sent

    def _link_command(self, uav_id: str, command: str, reason: str) -> BaseModel | None:
        now = self.clock()
        m = self.active
        a = m.current(uav_id) if m is not None and uav_id in m.uavs else None
        if command == "hold":
            return proto.Hold(reason=reason, assignment_id=a.id if a else None)
        if command == "resume":
            return proto.Resume(reason=reason, assignment_id=a.id if a else None)
        if command == "land":
            return proto.Land(reason=reason, issued_at=now)
        if command == "abort":
            return proto.Abort(reason=reason)
        if command == "return_home":
            graph = m.graph if m is not None else self.graph
            node = m.uavs[uav_id].node if m is not None and uav_id in m.uavs else graph.home_node(uav_id)
            nodes = graph.path(node, graph.home_node(uav_id))
            speed = self.scenario.uav(uav_id).cruise_speed
            return proto.ReturnHome(
                assignment_id=0, reason=reason, path=proto.path_points(nodes, graph.position), speed=speed
            )
        raise ValueError(f"unknown command {command!r}")

    def land_all(self, reason: str, via: str) -> dict[str, Any]:
        """Emergency: land every UAV now, over every route asked for, in one step."""
        issued = self.clock()
        link_sent = []
        if via in ("link", "both"):
            text = proto.encode(proto.Land(reason=reason, issued_at=issued, sync_id="land-all"))
            for uid, link in list(self.links.items()):
                self.send_text(link, text)
                link_sent.append(uid)
        mav_sent: list[int] = []
        if via in ("mavlink", "both") and self.mavlink is not None:
            mav_sent = self.mavlink.command("land")
        if self.active is not None and self.active.state in LIVE:
            with contextlib.suppress(Exception):
                self.active.abort(f"emergency land-all: {reason}")
            self.active = None
        self.bus.publish("land_all", None, None, reason=reason, link=link_sent, mavlink=mav_sent, issued_at=issued)
        return {"issued_at": issued, "link": sorted(link_sent), "mavlink": mav_sent}

    # ------------------------------------------------------------------ status
    def uav_status(self) -> list[dict[str, Any]]:
        from web.alerts import uav_levels

        out = []
        m = self.active
        levels = uav_levels(self)
        for u in self.scenario.uavs:
            live = self.live.get(u.id) or UavLive(u.id)
            link = self.links.get(u.id)
            rec = m.uavs.get(u.id) if m is not None else None
            out.append(
                {
                    "id": u.id,
                    "connected": link is not None,
                    "link": None
                    if link is None
                    else {
                        "remote": link.remote,
                        "received": link.received,
                        "sent": link.sent,
                        "errors": link.errors,
                        "scans": link.scans,
                        "connected_at": link.connected_at,
                    },
                    "offline_since": live.offline_since,
                    "telemetry": live.telemetry.model_dump() if live.telemetry else None,
                    "telemetry_age_s": None if live.received_at is None else round(time.time() - live.received_at, 3),
                    "mavlink": live.mavlink,
                    "held": u.id in self.held,
                    "alert": levels.get(u.id),
                    "mission": None
                    if rec is None
                    else {
                        "mission_id": m.id,
                        "phase": rec.phase,
                        "node": rec.node,
                        "active": rec.active,  # type: ignore[union-attr]
                        "assignment_id": rec.assignment_id,
                        "drop_reason": rec.drop_reason,
                        "method": m.method_of(u.id),  # type: ignore[union-attr]
                    },
                }
            )
        return out

    # ------------------------------------------------------------------ events
    def _persist_event(self, event: Event) -> None:
        self.store.add_event(event)

    def _fan_out(self, event: Event) -> None:
        """Send an event to the dashboards once it is stored (a dashboard's ``since`` cursor
        then never points past what a restarted server has)."""
        if self.dashboards:
            # the dashboards open now: one that connects meanwhile gets it from bus.recent()
            targets = list(self.dashboards)
            self.store.when_written(lambda: self._fan_out_now(event, targets))

    def _fan_out_now(self, event: Event, targets: list[DashboardClient]) -> None:
        live = [c for c in targets if c in self.dashboards]
        if not live:
            return
        import json

        text = json.dumps({"type": "event", "event": event.to_dict()}, default=str)
        for c in live:
            c.put(text)

    def _store_failed(self, message: str) -> None:
        """The store lost writes (disk full, a constraint): a critical event, at most one per 5 s."""
        log.error("store: %s", message)
        now = time.monotonic()
        if now - self._store_failed_at < 5.0:
            return
        self._store_failed_at = now
        m = self.active
        self.bus.publish("store_write_failed", m.id if m else None, None, message=message)

    # ------------------------------------------------------------------ maps
    def _on_mission_end(self, event: Event) -> None:
        if event.kind != "mission_state" or event.data.get("to") not in ("completed", "aborted"):
            return
        mid = event.mission_id
        if mid is None or mid not in self.maps or self.loop is None or not self.loop.is_running():
            return
        task = self.loop.create_task(self.build_map(mid))
        self._tasks.append(task)

    async def build_map(self, mission_id: str) -> MissionMap:
        """Merge a mission's clouds into its stored map (``<data_dir>/maps/<id>/``) off the event loop.

        Raises:
            NotFound: no scans for that mission.
            ValueError: the mapping package refused (the message says why).
        """
        loaded = self.maps.loaded(mission_id)
        builder = self.maps.get(mission_id) if loaded else await asyncio.to_thread(self.maps.get, mission_id)
        if builder is None:
            raise NotFound(f"no scans for mission {mission_id!r}")
        m = self.missions.get(mission_id)
        scenario = m.scenario if m is not None else self.scenario
        self.bus.publish("map_building", mission_id, None, uavs=builder.uav_ids())
        try:
            mm = await asyncio.to_thread(
                build_mission_map, builder, scenario, mission_id, self.settings.data_dir, evaluate=False
            )
        except Exception as exc:
            self.map_errors[mission_id] = f"{type(exc).__name__}: {exc}"
            self.bus.publish("map_failed", mission_id, None, error=self.map_errors[mission_id])
            raise
        self.built_maps[mission_id] = mm
        self.map_errors.pop(mission_id, None)
        frames = mm.record.get("frames", {})
        self.bus.publish(
            "map_built",
            mission_id,
            None,
            points=mm.record.get("points", {}),
            directory=str(mm.directory),
            registered={u: f.get("registered") for u, f in frames.items() if isinstance(f, dict)},
        )
        # A UAV the merge could not place is left out of the merged map: the operator loses
        # its part of the building and must know why (no overlap, an ambiguous building, a
        # prior the geometry contradicts).
        for u, f in frames.items():
            if isinstance(f, dict) and not f.get("registered"):
                self.bus.publish("map_uav_unregistered", mission_id, u, reason=f.get("reason", ""))
        return mm

    def stored_map(self, mission_id: str) -> MissionMap | None:
        """The merged map of a mission, built in this run or found under the data directory."""
        if mission_id in self.built_maps:
            return self.built_maps[mission_id]
        try:
            # By id only: the id is a URL segment, never a path (the CLI's form, a directory
            # path tried first, would let a request open any directory, or fail on a name
            # too long for the file system). mission_map_dir refuses unsafe ids (ValueError).
            mm = load_mission_map(mission_map_dir(self.settings.data_dir, mission_id))
        except (FileNotFoundError, ValueError):
            return None
        self.built_maps[mission_id] = mm
        return mm

    # ------------------------------------------------------------------ background work
    async def start(self) -> None:
        """Start the watchdog, telemetry flushing, dashboard telemetry and MAVLink."""
        self.loop = asyncio.get_running_loop()
        if self.settings.mavlink_enabled:
            try:
                self.mavlink = GroundStation(
                    self.settings.mavlink_host,
                    self.settings.mavlink_port,
                    self.mavlink_key(),
                    self.settings.mavlink_allow_unsigned,
                    on_update=self._on_mavlink,
                    on_reject=self._on_mavlink_reject,
                ).start()
            except (OSError, ValueError) as exc:
                log.error(
                    "MAVLink listener not started on udp %s:%d: %s",
                    self.settings.mavlink_host,
                    self.settings.mavlink_port,
                    exc,
                )
                self.bus.publish("mavlink_unavailable", None, None, error=str(exc))
        if self.settings.default_allocator.startswith("auto"):
            # spawn the planner worker now: it loads torch and the GAT while nobody waits
            from gcs.allocation.planner import shared_planner

            shared_planner().start(wait_s=0.0)
        self._tasks = [
            asyncio.create_task(self._watchdog(), name="watchdog"),
            asyncio.create_task(self._flush_telemetry(), name="telemetry-flush"),
            asyncio.create_task(self._dashboard_telemetry(), name="dashboard-telemetry"),
        ]
        self._tasks += [asyncio.create_task(self._rebuild_lost_map(mid)) for mid in self._maps_lost_in_crash()]

    def _maps_lost_in_crash(self) -> list[str]:
        """Ended missions with stored scans but no complete merged map (the server died first)."""
        out = []
        for mid, rec in self.finished.items():
            state = rec.state.value if hasattr(rec.state, "value") else str(rec.state)
            if state in ("completed", "aborted") and mid in self.maps and self.stored_map(mid) is None:
                out.append(mid)
        return out

    async def _rebuild_lost_map(self, mission_id: str) -> None:
        with contextlib.suppress(Exception):  # build_map publishes map_failed with the reason
            await self.build_map(mission_id)

    async def stop(self) -> None:
        for t in [*self._tasks, *self._plan_tasks]:
            t.cancel()
        for t in [*self._tasks, *self._plan_tasks]:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        self._flush_now()
        if self.mavlink is not None:
            self.mavlink.stop()
            self.mavlink = None
        self.scanlog.close()
        self.store.close()

    def mavlink_key(self) -> bytes | None:
        """The MAVLink signing key: the configured secret, else the key file (created if
        missing); None only when ``mavlink_unsigned`` turns signing off (an operator warning).

        Raises:
            ValueError: an empty secret or an unreadable key file.
        """
        s = self.settings
        if s.mavlink_unsigned:
            log.warning("MAVLink signing is OFF: anyone reaching udp port %d can command the vehicles", s.mavlink_port)
            self.bus.publish("mavlink_unsigned", None, None, severity="warning", reason="MAVLink signing is off")
            return None
        if s.mavlink_signing_key:
            return mavsign.signing_key(s.mavlink_signing_key)
        path = s.mavlink_key_file or s.data_dir / "mavlink.key"
        key = mavsign.load_or_create_key(path)
        log.info("MAVLink signing on with the key in %s (give the vehicles and agents the same file)", path)
        return key

    def _on_mavlink_reject(self, r: MavlinkRejection) -> None:
        """A refused MAVLink frame (receive thread): one ``mavlink_rejected`` event on the loop."""
        if self.loop is None:
            return
        self.loop.call_soon_threadsafe(self._publish_mavlink_reject, r)

    def _publish_mavlink_reject(self, r: MavlinkRejection) -> None:
        self.counters["mavlink_rejected"] += r.count
        self.bus.publish(
            "mavlink_rejected",
            None,
            None,
            severity="warning",
            reason=r.reason,
            address=r.address,
            sysid=r.sysid,
            compid=r.compid,
            count=r.count,
        )

    def _on_mavlink(self, vehicle: Vehicle) -> None:
        if self.loop is None:
            return
        self.loop.call_soon_threadsafe(self._apply_mavlink, vehicle.sysid, vehicle.to_dict())

    def _apply_mavlink(self, sysid: int, data: dict[str, Any]) -> None:
        by_sysid = {v: k for k, v in self.settings.mavlink_sysids.items()}
        ids = [u.id for u in self.scenario.uavs]
        uav = by_sysid.get(sysid) or (ids[sysid - 1] if not by_sysid and 1 <= sysid <= len(ids) else None)
        if uav is not None:
            live = self.live.setdefault(uav, UavLive(uav))
            live.mavlink, live.mavlink_sysid = data, sysid

    def check_links(self) -> list[Command]:
        """Drop UAVs offline past the timeout or under the battery floor (called by the watchdog)."""
        m = self.active
        if m is None or m.state != MissionState.RUNNING:
            return []
        out: list[Command] = []
        now = time.time()
        for uid, rec in m.uavs.items():
            if not rec.active or rec.phase == "finished":
                continue
            live = self.live.get(uid)
            if uid not in self.links:
                since = live.offline_since if live and live.offline_since else None
                if since is None and live is not None:
                    live.offline_since = since = now
                if since is not None and now - since >= self.settings.link_timeout_s:
                    out += m.drop(uid, f"link lost for {now - since:.1f} s (timeout {self.settings.link_timeout_s} s)")
            elif live is not None and live.telemetry is not None and live.telemetry.battery < self.settings.low_battery:
                pct = round(live.telemetry.battery * 100)
                out += m.drop(uid, f"battery {pct}% under {round(self.settings.low_battery * 100)}%", send_home=True)
        self.after_mission_message(m)
        return out

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(min(0.5, self.settings.link_timeout_s / 4))
            try:
                self.send(self.check_links())
                self.watch.tick()
                self.guard.evaluate()
            except Exception:
                log.exception("watchdog failed")

    def _flush_now(self) -> None:
        for live in self.live.values():
            if live.summary is not None:
                with contextlib.suppress(Exception):
                    self.store.save_telemetry(live.summary)

    async def _flush_telemetry(self) -> None:
        while True:
            await asyncio.sleep(self.settings.telemetry_flush_s)
            self._flush_now()

    async def _dashboard_telemetry(self) -> None:
        import json

        while True:
            await asyncio.sleep(1.0 / self.settings.dashboard_hz)
            if not self.dashboards:
                continue
            frame = []
            for uid, live in self.live.items():
                t = live.telemetry
                frame.append(
                    {
                        "id": uid,
                        "connected": uid in self.links,
                        "position": t.position if t else None,
                        "velocity": t.velocity if t else None,
                        "yaw": t.yaw if t else None,
                        "battery": t.battery if t else None,
                        "mode": t.mode if t else None,
                        "landed": t.landed if t else None,
                        "mavlink_position": (live.mavlink or {}).get("position"),
                    }
                )
            text = json.dumps({"type": "telemetry", "t": self.clock(), "uavs": frame})
            for c in list(self.dashboards):
                c.put(text)


__all__ = ["Conflict", "EditRefused", "Link", "NotFound", "Runtime", "locate_node"]
