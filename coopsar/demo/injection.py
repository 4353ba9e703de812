"""The demo's fault injection: when each fault falls due, how it is done, and what is recorded.

:class:`FaultInjection` is the part of :class:`coopsar.demo.runner.Demo` that acts on
the faults of its :class:`~coopsar.demo.runner.DemoConfig` (specs in
:mod:`coopsar.demo.faults`) from inside the mission poll loop: it SIGKILLs and restarts the
ground station, cuts and restores a UAV's relay, kills an agent, makes the graph edit
between missions, and notes children that die when nobody killed them. Each fault's
:class:`~coopsar.demo.report.FaultRecord` is filled in as it happens.
"""

from __future__ import annotations

import os
import signal
import time
from typing import TYPE_CHECKING, Any

from coopsar.demo.errors import DemoError
from coopsar.demo.faults import Fault, GraphEditStep, ServerKill
from coopsar.demo.report import Death, EditRecord, FaultRecord

if TYPE_CHECKING:
    from collections.abc import Callable

    from coopsar.demo.processes import Child, ProcessSet
    from coopsar.demo.report import DemoReport
    from coopsar.demo.runner import DemoConfig, _Uav


class FaultInjection:
    """Fault schedule and injection (a mixin of :class:`coopsar.demo.runner.Demo`)."""

    cfg: DemoConfig
    procs: ProcessSet
    server: Child | None
    port: int
    uavs: list[_Uav]
    report: DemoReport
    say: Callable[[str], None]

    if TYPE_CHECKING:  # provided by Demo

        def _start_server(self, port: int = 0, name: str = "server") -> None: ...

        def _http(self) -> Any: ...

        @staticmethod
        def _request(c: Any, method: str, path: str, **kw: Any) -> Any: ...

    def _plan_faults(self) -> None:
        """One :class:`FaultRecord` per configured fault, filled in as they are injected."""
        cfg = self.cfg
        self.server_events: list[dict[str, Any]] = []
        self.last_seq = 0
        self.mission_starts: list[float] = []
        self.expected_dead: set[str] = set()
        self.deaths_seen: set[str] = set()
        self.killed_agents: set[str] = set()
        self.awaiting_reconnect: list[FaultRecord] = []
        self.restarts = 0
        self.final_maps: dict[str, dict[str, Any]] = {}
        self.server_kills = [
            (k, FaultRecord("kill_server", "ground station", k.mission, f"{k.at_s:g} s into mission {k.mission}"))
            for k in cfg.server_kills
        ]
        self.outages = [
            (o, FaultRecord("link_outage", o.uav, o.mission, f"{o.at_s:g} s into mission {o.mission}"))
            for o in cfg.link_outages
        ]
        f = cfg.fault
        rec = None
        if f is not None:
            index = (
                f.index if f.index is not None else (cfg.missions.index(f.mission) if f.mission in cfg.missions else 0)
            )
            rec = FaultRecord("kill_agent", f.uav, index, f"after {f.after_tasks} tasks of mission {index}")
        self.agent_kill: tuple[Fault | None, FaultRecord | None] = (f, rec)
        self.report.faults = [r for _, r in self.server_kills] + [r for _, r in self.outages] + ([rec] if rec else [])

    # ------------------------------------------------------------------ faults
    def _elapsed(self, anchor: int) -> float | None:
        """Mission seconds since mission ``anchor`` started (None before it has)."""
        if anchor >= len(self.mission_starts):
            return None
        return (time.time() - self.mission_starts[anchor]) * self.cfg.speed

    def _now_in_mission(self) -> tuple[int, float]:
        """The current (latest started) mission's index and its mission seconds so far."""
        index = len(self.mission_starts) - 1
        return index, round(self._elapsed(index) or 0.0, 2)

    def _inject_due(self, c: Any, mid: str) -> None:
        """Inject the server kills and link outages that are due (called from the mission poll loop)."""
        for sk, rec in self.server_kills:
            el = self._elapsed(sk.mission)
            if not rec.injected and el is not None and el >= sk.at_s:
                self._kill_and_restart(sk, rec, c, mid)
        self._link_outages_due()

    def _link_outages_due(self, end_all: bool = False) -> None:
        """Cut the links whose outage is due and restore those whose time is up (all, with ``end_all``).

        Called from the mission poll loop and while waiting for the landings, so an outage
        that outlasts its mission still ends on time; ``end_all`` at the end of the run.
        """
        for lo, rec in self.outages:
            el = self._elapsed(lo.mission)
            relay = next(u.relay for u in self.uavs if u.id == lo.uav)
            if el is None or relay is None:
                continue
            if not rec.injected and el >= lo.at_s and not end_all:
                os.kill(relay.pid, signal.SIGUSR1)
                rec.injected, rec.start_wall = True, time.time()
                rec.mission, rec.at_s = self._now_in_mission()
                self.say(f"demo: fault injection: {lo.uav}'s link cut for {lo.duration_s:g} s")
            elif (
                rec.injected
                and rec.end_wall is None
                and (end_all or (time.time() - (rec.start_wall or 0.0)) * self.cfg.speed >= lo.duration_s)
            ):
                if relay.alive():
                    os.kill(relay.pid, signal.SIGUSR2)
                rec.end_wall = time.time()
                rec.duration_s = round((rec.end_wall - (rec.start_wall or rec.end_wall)) * self.cfg.speed, 2)
                rec.recovered["link_restored_at_s"] = self._now_in_mission()[1]
                self.say(f"demo: {lo.uav}'s link restored")

    def _maybe_kill_agent(self, index: int, spec: str, done: int) -> None:
        f, rec = self.agent_kill
        if f is None or rec is None or rec.injected or done < f.after_tasks:
            return
        if (f.index is not None and f.index != index) or (f.index is None and f.mission != spec):
            return
        victim = next(u for u in self.uavs if u.id == f.uav)
        assert victim.agent is not None
        self.say(f"demo: fault injection: killing agent {f.uav} (pid {victim.agent.pid})")
        self.expected_dead.add(victim.agent.name)
        self.procs.kill(victim.agent)
        self.killed_agents.add(f.uav)
        rec.injected, rec.start_wall = True, time.time()
        rec.end_wall, rec.duration_s = rec.start_wall, None
        rec.mission, rec.at_s = self._now_in_mission()
        rec.recovered["after_tasks"] = done

    def _kill_and_restart(self, sk: ServerKill, rec: FaultRecord, c: Any, mid: str) -> None:
        """SIGKILL the ground station, wait ``pause_s``, start it again on the same database, data and port."""
        assert self.server is not None
        before = self._map_points(c, mid)
        rec.recovered.update(mission_id=mid, state_before=self._mission_state(c, mid), map_points_before=before)
        self.say(f"demo: fault injection: SIGKILL the ground station (pid {self.server.pid})")
        rec.injected, rec.start_wall = True, time.time()
        rec.mission, rec.at_s = self._now_in_mission()
        self.expected_dead.add(self.server.name)
        self.procs.kill(self.server)
        time.sleep(sk.pause_s)
        self.restarts += 1
        self._start_server(port=self.port, name=f"server-{self.restarts + 1}")
        rec.end_wall = time.time()
        rec.duration_s = round((rec.end_wall - rec.start_wall) * self.cfg.speed, 2)
        missions = self._request(c, "GET", "/api/missions").json()
        rec.recovered.update(
            outage_wall_s=round(rec.end_wall - rec.start_wall, 2),
            state_after=self._mission_state(c, mid),
            missions_resumed=[m["id"] for m in missions if m["state"] in ("running", "paused")],
            map_points_after_restart=self._map_points(c, mid),
        )
        self.awaiting_reconnect.append(rec)
        self.say(
            f"demo: ground station back after {rec.recovered['outage_wall_s']} s (state {rec.recovered['state_after']})"
        )

    def _mission_state(self, c: Any, mid: str) -> str:
        r = self._request(c, "GET", f"/api/missions/{mid}")
        return str(r.json()["state"]) if r.status_code == 200 else f"unknown to the server ({r.status_code})"

    def _map_points(self, c: Any, mid: str) -> int | None:
        r = self._request(c, "GET", f"/api/maps/{mid}")
        return int(r.json().get("points", 0)) if r.status_code == 200 else None

    def _check_reconnected(self, c: Any) -> None:
        """Note when every living agent is connected again after a restart."""
        if not self.awaiting_reconnect:
            return
        want = len(self.uavs) - len(self.killed_agents)
        if self._request(c, "GET", "/api/health").json()["uavs_connected"] >= want:
            for rec in self.awaiting_reconnect:
                rec.recovered["uavs_reconnected_after_s"] = round(
                    (time.time() - (rec.end_wall or 0.0)) * self.cfg.speed, 2
                )
            self.awaiting_reconnect.clear()

    def _note_deaths(self, index: int) -> None:
        """Record children that died when nobody killed them; a dead ground station ends the run.

        Raises:
            DemoError: the ground station exited unexpectedly.
        """
        for ch in self.procs.children:
            if ch.alive() or ch.name in self.expected_dead or ch.name in self.deaths_seen:
                continue
            self.deaths_seen.add(ch.name)
            death = Death(ch.name, ch.popen.returncode, index, time.time(), ch.log_tail())
            self.report.deaths.append(death)
            self.say(f"demo: {ch.name} exited unexpectedly (code {death.code})")
            if ch is self.server:
                raise DemoError(f"the ground station exited unexpectedly (code {death.code}):\n{death.log_tail}")

    def _apply_edit(self, step: GraphEditStep) -> None:
        """Add a waypoint halfway along the longest edge, through the REST API the editor's clients use."""
        with self._http() as c:
            graph = self._request(c, "GET", "/api/scenario/graph").json()
            pos = {n["id"]: n["position"] for n in graph["nodes"]}
            edges = sorted(graph["edges"], key=lambda e: -float(e["length"]))
            last = None
            for e in edges[:5]:
                mid = [round((a + b) / 2.0, 3) for a, b in zip(pos[e["a"]], pos[e["b"]], strict=True)]
                r = self._request(c, "POST", "/api/scenario/nodes", json={"position": mid, "kind": "waypoint"})
                last = (f"POST /api/scenario/nodes waypoint at {mid} (middle of {e['a']}-{e['b']})", r)
                if r.status_code == 201:
                    break
            if last is None:
                raise DemoError("the graph has no edge to edit")
            request, r = last
            body = r.json()
            after = len(body["graph"]["nodes"]) if r.status_code == 201 else len(graph["nodes"])
            summary = body.get("summary") if r.status_code == 201 else str(body.get("detail") or body)
            self.report.edits.append(
                EditRecord(step.before_mission, request, r.status_code, str(summary), len(graph["nodes"]), after)
            )
            self.say(f"demo: graph edit: {request} -> {r.status_code} {summary}")
