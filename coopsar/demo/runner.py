"""``coopsar demo``: the whole system on one machine, each part a separate process on its real link.

It starts the ground station (``coopsar serve``), then for every UAV a SITL vehicle
(``coopsar sim vehicle``: physics, sensors, a MAVLink endpoint on UDP, a sensor channel on
TCP) and an onboard agent (``coopsar agent``) connected to both, exactly as a companion
computer is on a real airframe. It prints the dashboard URL, creates and starts each
mission through the operator REST API, waits for it to end, and prints the mission report.
Every process it started is stopped on success, on failure and on Ctrl-C (they run in
their own process groups; see :mod:`coopsar.demo.processes`).

Missions run in the configured order, each created once the previous one ended. Faults
(an agent killed, the ground station killed and restarted, a UAV's link silenced, a
graph edit between missions) are injected from the poll loop by
:class:`coopsar.demo.injection.FaultInjection`. A failure once the run has begun (a
time limit, a dead ground station, a failed request) never loses what was measured:
:meth:`Demo.run` returns the partial report with ``failure`` saying why.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import secrets
import signal
import sys
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsar.demo import witness
from coopsar.demo.errors import DemoError
from coopsar.demo.faults import Fault, GraphEditStep, LinkOutage, ServerKill, parse_fault
from coopsar.demo.injection import FaultInjection
from coopsar.demo.processes import Child, ProcessSet
from coopsar.demo.report import (
    DemoReport,
    Landing,
    MissionFigures,
    ScanFigures,
    UavFigures,
)
from coopsar.scenario import Scenario, load_scenario, shipped_scenario

URL_LINE = re.compile(r"listening on (http://[\w.\-]+:\d+)")


__all__ = ["Demo", "DemoConfig", "DemoError", "Fault", "GraphEditStep", "LinkOutage", "ServerKill", "parse_fault"]


def sign_in_link(base_url: str, token: str) -> str:
    """The dashboard link that signs in with ``token``: ``<base>/app/#token=<token>``.

    The token rides in the URL fragment, which browsers keep to themselves (never sent in
    a request, so never in an access log); the dashboard reads it and wipes it.
    """
    return f"{base_url.rstrip('/')}/app/#token={urllib.parse.quote(token, safe='')}"


@dataclass(frozen=True)
class DemoConfig:
    """What to run.

    Attributes:
        scenario: a shipped scenario name (``sapience``, ``demo``) or a scenario file.
        uavs: how many of the scenario's UAVs fly (the first N; default all).
        missions: scenario mission ids to run, in order.
        speed: simulation speed factor (vehicle seconds per wall second) for every process.
        policy: the agents' guidance (``learned``, ``apf``, ``auto``).
        allocator: mission allocator (default: the server's, auto: the anytime planner, 1 s).
        headless: do not open a browser, and exit once the missions end.
        run_dir: where logs, the database and maps go (default ``runs/demo/<time>``).
        mission_timeout_s: a mission not over after this many mission seconds fails.
        startup_timeout_s: wall seconds for every process to come up and connect (a fresh
            clone compiles the simulator's numba kernels on first use: minutes on a busy machine).
        fault: optional fault injection (kill one agent mid-mission).
        server_kills: SIGKILL the ground station and restart it (see :class:`ServerKill`).
        link_outages: silence one UAV's drone link for a while (see :class:`LinkOutage`).
        edits: waypoint-graph edits between missions (see :class:`GraphEditStep`).
        alert_window_s: mission seconds after a fault ends in which the server's alerts
            are credited to it.
        quiet: print only the report.
    """

    scenario: str = "sapience"
    uavs: int | None = None
    missions: tuple[str, ...] = ("mapping", "delivery")
    speed: float = 1.0
    policy: str = "learned"
    allocator: str | None = None
    headless: bool = True
    run_dir: Path | None = None
    mission_timeout_s: float = 1200.0
    startup_timeout_s: float = 300.0
    fault: Fault | None = None
    server_kills: tuple[ServerKill, ...] = ()
    link_outages: tuple[LinkOutage, ...] = ()
    edits: tuple[GraphEditStep, ...] = ()
    alert_window_s: float = 30.0
    quiet: bool = False
    extra_agent_args: tuple[str, ...] = ()
    extra_vehicle_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.speed > 0.0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.uavs is not None and self.uavs < 1:
            raise ValueError(f"uavs must be at least 1, got {self.uavs}")
        if not self.missions:
            raise ValueError("missions must name at least one scenario mission")
        n = len(self.missions)
        for what, anchor in [("server kill", k.mission) for k in self.server_kills] + [
            ("link outage", o.mission) for o in self.link_outages
        ]:
            if not 0 <= anchor < n:
                raise ValueError(f"{what} is anchored to mission {anchor}, but the run has missions 0..{n - 1}")
        for e in self.edits:
            if not 1 <= e.before_mission < n:
                raise ValueError(f"graph edit before mission {e.before_mission}: must be between 1 and {n - 1}")
        if self.fault is not None and self.fault.index is not None and not 0 <= self.fault.index < n:
            raise ValueError(f"agent kill in mission {self.fault.index}, but the run has missions 0..{n - 1}")


def resolve_scenario(name: str) -> Path:
    """A shipped scenario name or a path to a scenario file.

    Raises:
        DemoError: when it is neither.
    """
    p = Path(name)
    if p.suffix == ".json" or p.exists():
        if not p.is_file():
            raise DemoError(f"scenario file {p} does not exist")
        return p
    try:
        return Path(shipped_scenario(name))
    except (FileNotFoundError, KeyError, ValueError) as exc:
        raise DemoError(f"unknown scenario {name!r}: {exc}") from None


@dataclass
class _Uav:
    id: str
    token: str
    mavlink_port: int
    sensor_port: int
    relay_port: int = 0
    vehicle: Child | None = None
    agent: Child | None = None
    relay: Child | None = None
    log_offset: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)


class Demo(FaultInjection):
    """One demo run (see the module docstring). Use :meth:`run`."""

    def __init__(self, config: DemoConfig, out: Callable[[str], None] | None = None) -> None:
        self.cfg = config
        self.say = out or (lambda s: print(s, flush=True))
        self.scenario_path = resolve_scenario(config.scenario)
        self.scenario: Scenario = load_scenario(self.scenario_path)
        n = len(self.scenario.uavs) if config.uavs is None else config.uavs
        if n > len(self.scenario.uavs):
            raise DemoError(f"scenario {self.scenario.name!r} has {len(self.scenario.uavs)} UAVs, asked for {n}")
        missing = [m for m in config.missions if m not in {x.id for x in self.scenario.missions}]
        if missing:
            have = ", ".join(x.id for x in self.scenario.missions) or "none"
            raise DemoError(f"scenario {self.scenario.name!r} has no mission {', '.join(missing)}; it has: {have}")
        ids = {u.id for u in self.scenario.uavs[:n]}
        for who in [o.uav for o in config.link_outages] + ([config.fault.uav] if config.fault else []):
            if who not in ids:
                raise DemoError(f"fault names UAV {who!r}, but the flying UAVs are {', '.join(sorted(ids))}")
        stamp = time.strftime("%Y%m%d-%H%M%S") + f"-{secrets.token_hex(2)}"
        self.run_dir = Path(config.run_dir) if config.run_dir else Path("runs/demo") / stamp
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.uavs = [_Uav(u.id, secrets.token_urlsafe(12), 0, 0) for u in self.scenario.uavs[:n]]
        self.operator_token = secrets.token_urlsafe(18)
        self.viewer_token = secrets.token_urlsafe(18)
        self.procs = ProcessSet(self.run_dir / "logs")
        self.url = ""
        self.port = 0
        self.server: Child | None = None
        self.policy_used = config.policy
        self.report = DemoReport(
            scenario=self.scenario.name,
            uavs=len(self.uavs),
            speed=config.speed,
            policy=config.policy,
            run_dir=str(self.run_dir),
        )
        self._plan_faults()

    # ------------------------------------------------------------------ processes
    def _python(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "coopsar", *args]

    def _start_server(self, port: int = 0, name: str = "server") -> None:
        env = {
            "COOPSAR_UAV_TOKENS": json.dumps({u.id: u.token for u in self.uavs}),
            "COOPSAR_OPERATOR_TOKENS": json.dumps([self.operator_token]),
            "COOPSAR_VIEWER_TOKENS": json.dumps([self.viewer_token]),
        }
        argv = self._python(
            "serve",
            "--scenario",
            str(self.scenario_path),
            "--port",
            str(port),
            "--db",
            str(self.run_dir / "gcs.db"),
            "--data-dir",
            str(self.run_dir / "data"),
            "--time-scale",
            f"{self.cfg.speed:g}",
            "--no-mavlink",
        )
        if self.cfg.allocator:
            argv += ["--allocator", self.cfg.allocator]
        server = self.procs.start(name, argv, env)
        self.server = server
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while time.monotonic() < deadline:
            m = URL_LINE.search(server.log_path.read_text(errors="replace"))
            if m:
                self.url = m.group(1)
                self.port = int(self.url.rsplit(":", 1)[1])
                break
            if not server.alive():
                raise DemoError(f"the ground station exited (code {server.popen.returncode}):\n{server.log_tail()}")
            time.sleep(0.1)
        else:
            raise DemoError(f"the ground station did not come up in {self.cfg.startup_timeout_s:.0f} s")
        self._wait_http()

    def _http(self) -> Any:
        import httpx

        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.operator_token}"}, timeout=120.0
        )

    @staticmethod
    def _request(c: Any, method: str, path: str, **kw: Any) -> Any:
        """One REST call, retried on a dropped keep-alive connection (idle sockets get closed)."""
        import httpx

        for attempt in range(3):
            try:
                return c.request(method, path, **kw)
            except httpx.TransportError:
                if attempt == 2:
                    raise
                time.sleep(0.5)
        raise AssertionError("unreachable")

    def _wait_http(self) -> None:
        import httpx

        deadline = time.monotonic() + self.cfg.startup_timeout_s
        with self._http() as c:
            while time.monotonic() < deadline:
                try:
                    if c.get("/api/health").status_code == 200:
                        return
                except httpx.HTTPError:
                    pass
                time.sleep(0.2)
        raise DemoError("the ground station does not answer /api/health")

    def _start_uav(self, u: _Uav) -> None:
        u.vehicle = self.procs.start(
            f"vehicle-{u.id}",
            self._python(
                "sim",
                "vehicle",
                "--scenario",
                str(self.scenario_path),
                "--uav",
                u.id,
                "--mavlink",
                "udpin:127.0.0.1:0",
                "--sensors",
                "127.0.0.1:0",
                "--speed",
                f"{self.cfg.speed:g}",
                "--mavlink-key-file",
                str(self._mavlink_key_file()),
                *self.cfg.extra_vehicle_args,
            ),
        )
        ready = self._ready_line(u.vehicle)
        u.mavlink_port = int(ready["mavlink"]["port"])
        u.sensor_port = int(ready["sensors"]["port"])
        if any(o.uav == u.id for o in self.cfg.link_outages):
            u.relay = self.procs.start(
                f"relay-{u.id}", [sys.executable, "-m", "coopsar.demo.relay", "--upstream", f"127.0.0.1:{self.port}"]
            )
            u.relay_port = int(self._ready_line(u.relay)["port"])
        u.agent = self._start_agent(u)

    def _mavlink_key_file(self) -> Path:
        """The run's MAVLink signing key (random, mode 0600), shared by its vehicles and agents."""
        from coopsar.mavsign import load_or_create_key

        path = self.run_dir / "mavlink.key"
        load_or_create_key(path)
        return path

    def _ready_line(self, child: Child) -> dict[str, Any]:
        """The vehicle's ``{"event": "ready", ...}`` line with the ports it bound."""
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while time.monotonic() < deadline:
            for line in child.log_path.read_text(errors="replace").splitlines():
                if line.startswith("{") and '"ready"' in line:
                    with contextlib.suppress(json.JSONDecodeError):
                        info = json.loads(line)
                        if info.get("event") == "ready":
                            return info
            if not child.alive():
                raise DemoError(f"{child.name} exited (code {child.popen.returncode}):\n{child.log_tail()}")
            time.sleep(0.1)
        raise DemoError(f"{child.name} did not report ready within {self.cfg.startup_timeout_s:.0f} s")

    def _start_agent(self, u: _Uav) -> Child:
        return self.procs.start(
            f"agent-{u.id}",
            self._python(
                "agent",
                "--uav",
                u.id,
                "--gcs",
                (f"ws://127.0.0.1:{u.relay_port}" if u.relay else self.url.replace("http://", "ws://")) + "/ws/uav",
                "--mavlink",
                f"udpout:127.0.0.1:{u.mavlink_port}",
                "--mavlink-key-file",
                str(self._mavlink_key_file()),
                "--sensors",
                f"127.0.0.1:{u.sensor_port}",
                "--speed",
                f"{self.cfg.speed:g}",
                "--policy",
                self.cfg.policy,
                "--home-floor-z",
                f"{self.scenario.uav(u.id).home.position[2]:g}",
                "--trace-hz",
                "1",
                "--connect-timeout",
                f"{self.cfg.startup_timeout_s:g}",
                *self.cfg.extra_agent_args,
            ),
            env={"COOPSAR_UAV_TOKEN": u.token},
        )

    def _check_alive(self, allow: set[str] = frozenset()) -> None:  # type: ignore[assignment]
        for c in self.procs.children:
            if c.name not in allow and not c.alive():
                raise DemoError(f"{c.name} exited (code {c.popen.returncode}):\n{c.log_tail()}")

    def _wait_connected(self) -> None:
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        with self._http() as c:
            while time.monotonic() < deadline:
                self._check_alive()
                health = self._request(c, "GET", "/api/health").json()
                if health["uavs_connected"] >= len(self.uavs):
                    return
                time.sleep(0.3)
        raise DemoError(f"not every agent connected within {self.cfg.startup_timeout_s:.0f} s")

    # ------------------------------------------------------------------ agent events
    def _read_events(self) -> None:
        for u in self.uavs:
            if u.agent is None:
                continue
            try:
                with open(u.agent.log_path, "rb") as fh:
                    fh.seek(u.log_offset)
                    data = fh.read()
            except OSError:
                continue
            end = data.rfind(b"\n")
            if end < 0:
                continue
            u.log_offset += end + 1
            for line in data[: end + 1].splitlines():
                if line.startswith(b"{"):
                    with contextlib.suppress(json.JSONDecodeError):
                        u.events.append(json.loads(line))

    def _policy_from_events(self) -> None:
        names = {e.get("policy") for u in self.uavs for e in u.events if e.get("event") == "agent_start"}
        names.discard(None)
        if names:
            self.policy_used = ", ".join(sorted(names))

    # ------------------------------------------------------------------ server events
    def _read_server_events(self, c: Any) -> None:
        """Fetch the server's new events, each stamped with the wall time we first saw it.

        The server's event times follow its mission clock, which is scaled and starts
        again when the server restarts, so fault windows are matched on ``seen_wall``.
        """
        while True:
            r = self._request(c, "GET", "/api/events", params={"since": self.last_seq, "limit": 5000})
            if r.status_code != 200:
                return
            batch = r.json()
            now = time.time()
            for e in batch:
                e["seen_wall"] = now
                self.server_events.append(e)
                self.last_seq = max(self.last_seq, int(e["seq"]))
            if len(batch) < 5000:
                return

    # ------------------------------------------------------------------ missions
    def _create_and_start(self, c: Any, spec: str) -> str:
        body: dict[str, Any] = {"mission": spec}
        if self.cfg.allocator:
            body["allocator"] = self.cfg.allocator
        r = self._request(c, "POST", "/api/missions", json=body)
        if r.status_code != 201:
            raise DemoError(f"creating mission {spec!r} failed: {r.status_code} {r.text}")
        mid = str(r.json()["id"])
        r = self._request(c, "POST", f"/api/missions/{mid}/start")
        if r.status_code != 200:
            raise DemoError(f"starting mission {mid} failed: {r.status_code} {r.text}")
        return mid

    def _run_mission(self, index: int, spec: str) -> tuple[MissionFigures, str | None]:
        """Fly one mission, injecting the faults that fall due; its figures and why it failed (if it did)."""
        cfg = self.cfg
        failure = None
        with self._http() as c:
            self._read_server_events(c)
            mid = self._create_and_start(c, spec)
            t0 = time.time()
            self.mission_starts.append(t0)
            self.say(f"demo: mission {mid} ({spec}, {index + 1} of {len(cfg.missions)}) started")
            last_done = -1
            t_over = t0
            while True:
                time.sleep(0.5)
                self._read_events()
                self._note_deaths(index)
                self._inject_due(c, mid)
                self._read_server_events(c)
                snap = self._request(c, "GET", f"/api/missions/{mid}").json()
                if snap["done"] != last_done and not cfg.quiet:
                    last_done = snap["done"]
                    self.say(f"demo: {mid} {snap['done']}/{snap['total']} tasks done")
                self._maybe_kill_agent(index, spec, int(snap["done"]))
                self._check_reconnected(c)
                if snap["state"] in ("completed", "aborted"):
                    t_over = time.time()
                    break
                crashed = [
                    u.id for u in self.uavs if any(e["event"] == "collision" and e["wall"] >= t0 for e in u.events)
                ]
                if crashed:
                    self.say(f"demo: {', '.join(crashed)} crashed; aborting mission {mid}")
                    self._request(c, "POST", f"/api/missions/{mid}/abort")
                    time.sleep(1.0)
                    t_over = time.time()
                    break
                if (time.time() - t0) * cfg.speed > cfg.mission_timeout_s:
                    self._request(c, "POST", f"/api/missions/{mid}/abort")
                    failure = (
                        f"mission {mid} ({spec}) not over after {cfg.mission_timeout_s:.0f} s: "
                        f"{snap['done']}/{snap['total']} tasks done, state {snap['state']}"
                    )
                    self.say(f"demo: {failure}; aborted it")
                    t_over = time.time()
                    break
            self._wait_landed(set(self.killed_agents), t_timeout=60.0)
            self._read_events()
            self._read_server_events(c)
            figures = self._collect(c, index, spec, mid, t0, t_over)
        return figures, failure

    def _collect(self, c: Any, index: int, spec: str, mid: str, t0: float, t_over: float) -> MissionFigures:
        """The mission's figures from the server's report, its map, its events and the agents' logs.

        Scans are counted from the start to the moment the mission was seen over: later
        ones (the flight home) go to the server's "unassigned" map, not this mission's.
        """
        t1 = time.time()
        report = self._request(c, "GET", f"/api/missions/{mid}/report").json()
        rm = self._request(c, "GET", f"/api/maps/{mid}")
        map_info = rm.json() if rm.status_code == 200 else None
        map_points = int(map_info.get("points", 0)) if map_info else None
        figures = self._figures(spec, mid, report, map_points, t0)
        figures.index = index
        figures.scans = self._scan_figures(map_info, t0, t_over)
        server_events = [e for e in self.server_events if e.get("mission_id") == mid]
        agent_events = [e for u in self.uavs for e in u.events if t0 <= e.get("wall", 0.0) <= t1]
        figures.tasks_done_twice = witness.tasks_done_twice(server_events, agent_events)
        figures.alerts = witness.alerts_between(({**e, "t": e["seen_wall"]} for e in self.server_events), t0, t1 + 1.0)
        for rec in self.report.faults:
            if rec.kind == "kill_server" and rec.recovered.get("mission_id") == mid:
                rec.recovered["map_points_at_mission_end"] = map_points
        return figures

    def _scan_figures(self, map_info: dict[str, Any] | None, t0: float, t1: float) -> ScanFigures:
        uavs = (map_info or {}).get("uavs", {}) or {}

        def total(key: str) -> int | None:
            return witness.summed(int(v[key]) if isinstance(v.get(key), int | float) else None for v in uavs.values())

        return ScanFigures(
            sent=witness.summed(witness.counter_delta(u.events, "scans_sent", t0, t1) for u in self.uavs),
            acked=witness.summed(witness.counter_delta(u.events, "scans_acked", t0, t1) for u in self.uavs),
            stored=total("stored"),
            in_map=None if total("scans") is None else int(total("scans") or 0) + int(total("depth_scans") or 0),
            duplicates=total("duplicates"),
            stale=total("stale"),
        )

    def _wait_landed(self, skip: set[str], t_timeout: float) -> None:
        """Wait until every flying agent reports it is on the ground (after the mission ends).

        An agent that is no longer running (killed, or dead unexpectedly) is not waited for:
        it can never report its landing, and its vehicle's own failsafe brings it down.
        """
        deadline = time.monotonic() + t_timeout / min(self.cfg.speed, 1.0)
        while time.monotonic() < deadline:
            self._read_events()
            self._link_outages_due()
            pending = []
            for u in self.uavs:
                if u.id in skip or u.agent is None or not u.agent.alive():
                    continue
                kinds = [e["event"] for e in u.events]
                last_land = max((i for i, k in enumerate(kinds) if k == "landed"), default=-1)
                last_air = max((i for i, k in enumerate(kinds) if k in ("takeoff", "airborne")), default=-1)
                if last_air > last_land:
                    pending.append(u.id)
            if not pending:
                return
            time.sleep(0.3)

    def _figures(self, spec: str, mid: str, rep: dict[str, Any], map_points: int | None, t0: float) -> MissionFigures:
        speed = self.cfg.speed
        t_end = t0 + (rep.get("duration_s") or 0.0) / speed + 5.0
        uavs: list[UavFigures] = []
        landings: list[Landing] = []
        collisions = 0
        for u in self.uavs:
            ev = [e for e in u.events if t0 <= e.get("wall", 0) <= max(t_end, time.time())]
            odo = [e["odo"] for e in ev if "odo" in e]
            flown = (odo[-1] - odo[0]) if len(odo) >= 2 else 0.0
            starts = [e["t"] for e in ev if e["event"] == "assignment"]
            ends = [e["t"] for e in ev if e["event"] in ("landed", "arrived")]
            vehicle_time = (max(ends) - min(starts)) if starts and ends else 0.0
            coll = sum(1 for e in ev if e["event"] == "collision")
            shares = [e["policy_share"] for e in ev if "policy_share" in e]
            collisions += coll
            per = rep.get("per_uav", {}).get(u.id, {})
            uavs.append(
                UavFigures(
                    uav=u.id,
                    tasks=list(per.get("tasks_done", [])),
                    graph_distance_m=float(per.get("travelled_m", 0.0)),
                    flown_distance_m=round(flown, 2),
                    time_s=round(max(vehicle_time, 0.0), 2),
                    collisions=coll,
                    policy_share=shares[-1] if shares else None,
                    dropped=per.get("drop_reason", "") or "",
                )
            )
            sync_ids = {e.get("sync_id") for e in ev if e["event"] == "land_command" and e.get("sync_id")}
            synced_after = [e["wall"] for e in ev if e["event"] == "land_command" and e.get("sync_id") in sync_ids]
            for e in ev:
                if e["event"] == "landed" and e.get("assignment") is not None and rep.get("kind") == "delivery":
                    sync = any(0 <= e["wall"] - s < 30.0 / speed for s in synced_after)
                    landings.append(Landing(u.id, e.get("node"), round((e["wall"] - t0) * speed, 2), sync))
        landings.sort(key=lambda x: x.t_s)
        gap = None
        deliveries = None
        if rep.get("kind") == "delivery":
            deliveries = sum(1 for t in rep.get("tasks", []) if t.get("status") == "done")
            at_points = [ld for ld in landings if ld.node in {t["node"] for t in rep.get("tasks", [])}]
            if len(at_points) >= 2:
                gap = round(abs(at_points[-1].t_s - at_points[-2].t_s), 3)
        return MissionFigures(
            vehicle_time_s=round(max((u.time_s for u in uavs), default=0.0), 2),
            mission_id=mid,
            kind=str(rep.get("kind", spec)),
            state=str(rep.get("state")),
            duration_s=rep.get("duration_s"),
            tasks_done_s=rep.get("tasks_done_s"),
            tasks_done=int(rep.get("done", 0)),
            tasks_total=int(rep.get("total", 0)),
            conflicts_detected=int(rep.get("conflicts_detected", 0)),
            conflicts_unresolved=int(rep.get("conflicts_unresolved", 0)),
            collisions=collisions,
            map_points=map_points,
            uavs=uavs,
            landings=landings,
            final_landing_gap_s=gap,
            deliveries=deliveries,
        )

    # ------------------------------------------------------------------ the run
    def run(self) -> DemoReport:
        """Start everything, fly the missions, stop everything; returns the report, partial on failure.

        Nothing is raised for a failure once the run has begun: a part that does not
        start, a mission past its time limit, a dead ground station or a failed request
        ends the run with ``report.ok`` false and ``report.failure`` saying why, and the
        figures gathered until then (every process is stopped first).
        """
        import httpx

        report = self.report
        t_start = time.time()
        missions_over = False
        with contextlib.suppress(ValueError):  # not the main thread: nothing to shield
            signal.signal(signal.SIGINT, _interrupt_once)
        try:
            self._start_all()
            self._fly()
            missions_over = True
            if not self.cfg.headless:
                self.say("demo: missions over; the ground station stays up for inspection. Ctrl-C to stop.")
                while True:
                    time.sleep(1.0)
        except DemoError as exc:
            report.failure = str(exc)
        except httpx.HTTPError as exc:
            report.failure = f"a ground-station request failed: {exc!r}"
        except KeyboardInterrupt:
            if not missions_over:
                report.failure = "interrupted (Ctrl-C) before the missions were over"
            # Stopping takes seconds (agents' exit summaries, the maps, the report); a second
            # Ctrl-C must not cut that short and leave the operator with no report.
            with contextlib.suppress(ValueError):  # not the main thread: nothing to shield
                signal.signal(signal.SIGINT, signal.SIG_IGN)
            self.say("demo: stopping; writing the report (Ctrl-C again is ignored until it is printed)")
        finally:
            with contextlib.suppress(OSError):
                self._link_outages_due(end_all=True)
            # Agents first: their exit summaries are then their final scan counters, and no
            # scan is acknowledged after the maps are read (a landed-late or crashed UAV keeps
            # scanning; reading the maps first counted its last acks as "in no map").
            self._stop_agents()
            self._fetch_all_maps()
            self.procs.stop_all()
            self._read_events()  # the agents' exit summaries
            self._finish_report()
            (self.run_dir / "report.json").write_text(json.dumps(report.to_json(), indent=2, default=str))
            if not self.cfg.quiet:
                self.say(f"demo: stopped all processes after {time.time() - t_start:.0f} s wall")
        return report

    def _start_all(self) -> None:
        self._start_server()
        self._announce()
        for u in self.uavs:
            self._start_uav(u)
        self._wait_connected()
        self.say(f"demo: {len(self.uavs)} UAV(s) connected (logs in {self.run_dir})")

    def _announce(self) -> str:
        """Print the operator's sign-in link (and open it unless headless); returns it."""
        # The report keeps the bare address; the printed sign-in link carries the token in
        # its fragment, which browsers never send to the server (so no log can hold it).
        self.report.url = f"{self.url}/app/"
        link = sign_in_link(self.url, self.operator_token)
        self.say(f"demo: ground station at {link}")
        if not self.cfg.headless:
            import webbrowser

            webbrowser.open(link)
        return link

    def _fly(self) -> None:
        """The missions in order, each after the previous one ended (and any graph edit due)."""
        report = self.report
        for index, spec in enumerate(self.cfg.missions):
            for step in self.cfg.edits:
                if step.before_mission == index:
                    self._apply_edit(step)
            figures, failure = self._run_mission(index, spec)
            report.missions.append(figures)
            if failure:
                raise DemoError(failure)
            if not figures.completed:
                raise DemoError(f"mission {figures.mission_id} ({spec}) ended {figures.state}; the sequence stops")

    def _stop_agents(self) -> None:
        """Stop every agent still running (SIGTERM: each prints its exit summary)."""
        for u in self.uavs:
            if u.agent is not None and u.agent.alive():
                try:
                    self.procs.stop(u.agent)
                except Exception as exc:  # stop_all tries again; keep going
                    self.say(f"demo: could not stop {u.agent.name}: {exc}")

    def _fetch_all_maps(self) -> None:
        """Every map the server holds (each mission's, and scans that came between missions), per UAV.

        Best effort: a run that failed because the server is gone has none to read.
        """
        import httpx

        if self.server is None or not self.server.alive():
            return
        with contextlib.suppress(httpx.HTTPError, ValueError, KeyError), self._http() as c:
            r = self._request(c, "GET", "/api/maps")
            if r.status_code == 200:
                self.final_maps = {m["mission_id"]: m.get("uavs", {}) for m in r.json()}

    def _scan_totals(self) -> dict[str, dict[str, Any]]:
        """Per UAV over the whole run: scans its agent sent and had acknowledged, against those in the maps.

        The server acknowledges a scan it added to a map, a duplicate of one it holds, or
        a stale one it refused; so ``lost`` = acknowledged - in the maps - duplicates
        counts acknowledged scans that are in no map (stale ones, or those a crashed
        server held only in memory). ``exact`` is true when the agent printed its exit
        summary (final counters); a killed agent's are its last 1 Hz trace, up to a
        second short, which makes ``lost`` read low (never high) for it.
        """
        out: dict[str, dict[str, Any]] = {}
        for u in self.uavs:
            summary = next((e for e in reversed(u.events) if e.get("event") == "summary"), None)
            traced = [e for e in u.events if "scans_acked" in e]
            last = summary or (traced[-1] if traced else None)
            mine = [v for m in self.final_maps.values() for k, v in m.items() if k == u.id]
            acked = None if last is None else last.get("scans_acked")
            # LiDAR scans in the map plus depth-camera frames in the search's clouds: both acked
            in_maps = (
                sum(int(v.get("scans", 0)) + int(v.get("depth_scans", 0)) for v in mine) if self.final_maps else None
            )
            dups = sum(int(v.get("duplicates", 0)) for v in mine) if self.final_maps else None
            out[u.id] = {
                "sent": None if last is None else last.get("scans_sent"),
                "acked": acked,
                "in_maps": in_maps,
                "duplicates": dups,
                "stale": sum(int(v.get("stale", 0)) for v in mine) if self.final_maps else None,
                # Acknowledged but in no map (a duplicate's first copy is in one): > 0 is data lost.
                "lost": None if acked is None or in_maps is None or dups is None else int(acked) - in_maps - dups,
                # Stored by the server, ack not yet seen when the agent stopped (after its drain):
                # a negative "lost" up to this is in flight, not an accounting error.
                "pending_at_exit": None if summary is None else summary.get("scans_pending"),
                "exact": summary is not None,
            }
        return out

    def _finish_report(self) -> None:
        """Totals, alerts per fault, problems and the verdict, whatever state the run ended in."""
        report = self.report
        self._policy_from_events()
        report.policy = self.policy_used
        report.total_time_s = round(sum(m.duration_s or 0.0 for m in report.missions), 2)
        window = self.cfg.alert_window_s / self.cfg.speed
        seen = [{**e, "t": e["seen_wall"]} for e in self.server_events]
        for rec in report.faults:
            if rec.injected and rec.start_wall is not None:
                t1 = (rec.end_wall or time.time()) + window
                rec.alerts = witness.fault_alerts(seen, rec.kind, rec.target, rec.start_wall, t1)
                if rec.kind == "kill_server":
                    self._note_restored(rec, seen, t1)
        report.scans_by_uav = self._scan_totals()
        report.problems = self._problems(report)
        report.notes = [
            f"mission {m.mission_id}: the server reported {m.conflicts_unresolved} path conflict(s) it could not"
            " resolve by holding or rerouting (see its events); no collision followed"
            for m in report.missions
            if m.conflicts_unresolved and not m.collisions
        ]
        if report.missions and all(m.scans is not None and m.scans.stored is None for m in report.missions):
            report.notes.append("scans stored: the ground station does not report a durable-store count (n/a)")
        report.ok = not report.problems and report.failure is None

    @staticmethod
    def _note_restored(rec: Any, seen: list[dict[str, Any]], t1: float) -> None:
        """What the restarted ground station says it rebuilt from disk (its ``scans_restored`` events)."""
        restored = [e for e in seen if e.get("kind") == "scans_restored" and (rec.start_wall or 0.0) <= e["t"] <= t1]
        for e in restored:
            d = e.get("data") or {}
            key = e.get("mission_id") or "unassigned"
            rec.recovered[f"scans_restored_{key}"] = {k: d.get(k) for k in ("scans", "points", "unreadable")}

    def _problems(self, report: DemoReport) -> list[str]:
        out = []
        for m in report.missions:
            if not m.completed:
                out.append(f"mission {m.mission_id} ({m.kind}) ended {m.state}")
            if m.collisions:
                out.append(f"mission {m.mission_id}: {m.collisions} collision(s)")
            if m.kind == "delivery" and m.final_landing_gap_s is not None and m.final_landing_gap_s > 1.0:
                out.append(f"mission {m.mission_id}: final landings {m.final_landing_gap_s:.2f} s apart (> 1 s)")
        for d in report.deaths:
            out.append(f"{d.name} exited unexpectedly (code {d.code}) during mission {d.mission}")
        for f in report.faults:
            if not f.injected:
                out.append(f"fault {f.kind} {f.target} never injected (due {f.planned})")
        for e in report.edits:
            if e.status != 201:
                out.append(f"graph edit before mission {e.before_mission} refused: {e.status} {e.summary}")
        return out


def finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)


def _interrupt_once(_signum: int, _frame: object) -> None:
    """The first Ctrl-C stops the demo; any later one is ignored from that instant.

    Ignoring it only in the ``except KeyboardInterrupt`` clause left a window: a second
    Ctrl-C that landed before it (or inside the clean-up) cut the clean-up short, and the
    children and threads left behind kept the process from exiting.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt
