"""``coopsar demo``: the whole system on one machine, each part a separate process on its real link.

It starts the ground station (``coopsar serve``), then for every UAV a SITL vehicle
(``coopsar sim vehicle``: physics, sensors, a MAVLink endpoint on UDP, a sensor channel on
TCP) and an onboard agent (``coopsar agent``) connected to both, exactly as a companion
computer is on a real airframe. It prints the dashboard URL, creates and starts each
mission through the operator REST API, waits for it to end, and prints the mission report.
Every process it started is stopped on success, on failure and on Ctrl-C (they run in
their own process groups; see :mod:`coopsar.demo.processes`).
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import secrets
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsar.demo.processes import Child, ProcessSet
from coopsar.demo.report import DemoReport, Landing, MissionFigures, UavFigures
from coopsar.scenario import Scenario, load_scenario, shipped_scenario

URL_LINE = re.compile(r"listening on (http://[\w.\-]+:\d+)")


class DemoError(RuntimeError):
    """The demo could not run or a mission failed; the message says which part and why."""


@dataclass(frozen=True)
class Fault:
    """Kill one UAV's agent (SIGKILL, no goodbye) once the mission has ``after_tasks`` tasks done."""

    uav: str
    after_tasks: int = 2
    mission: str = "mapping"


@dataclass(frozen=True)
class DemoConfig:
    """What to run.

    Attributes:
        scenario: a shipped scenario name (``sapience``, ``demo``) or a scenario file.
        uavs: how many of the scenario's UAVs fly (the first N; default all).
        missions: scenario mission ids to run, in order.
        speed: simulation speed factor (vehicle seconds per wall second) for every process.
        policy: the agents' guidance (``learned``, ``apf``, ``auto``).
        allocator: mission allocator (default: the server's, GAT).
        headless: do not open a browser, and exit once the missions end.
        run_dir: where logs, the database and maps go (default ``runs/demo/<time>``).
        mission_timeout_s: a mission not over after this many mission seconds fails.
        startup_timeout_s: wall seconds for every process to come up and connect (a fresh
            clone compiles the simulator's numba kernels on first use: minutes on a busy machine).
        fault: optional fault injection (kill one agent mid-mission).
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
    quiet: bool = False
    extra_agent_args: tuple[str, ...] = ()
    extra_vehicle_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.speed > 0.0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.uavs is not None and self.uavs < 1:
            raise ValueError(f"uavs must be at least 1, got {self.uavs}")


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
    vehicle: Child | None = None
    agent: Child | None = None
    log_offset: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)


class Demo:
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
        stamp = time.strftime("%Y%m%d-%H%M%S") + f"-{secrets.token_hex(2)}"
        self.run_dir = Path(config.run_dir) if config.run_dir else Path("runs/demo") / stamp
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.uavs = [_Uav(u.id, secrets.token_urlsafe(12), 0, 0) for u in self.scenario.uavs[:n]]
        self.operator_token = secrets.token_urlsafe(18)
        self.viewer_token = secrets.token_urlsafe(18)
        self.procs = ProcessSet(self.run_dir / "logs")
        self.url = ""
        self.policy_used = config.policy

    # ------------------------------------------------------------------ processes
    def _python(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "coopsar", *args]

    def _start_server(self) -> None:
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
            "0",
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
        server = self.procs.start("server", argv, env)
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while time.monotonic() < deadline:
            m = URL_LINE.search(server.log_path.read_text(errors="replace"))
            if m:
                self.url = m.group(1)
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
                *self.cfg.extra_vehicle_args,
            ),
        )
        ready = self._ready_line(u.vehicle)
        u.mavlink_port = int(ready["mavlink"]["port"])
        u.sensor_port = int(ready["sensors"]["port"])
        u.agent = self._start_agent(u)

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
                self.url.replace("http://", "ws://") + "/ws/uav",
                "--mavlink",
                f"udpout:127.0.0.1:{u.mavlink_port}",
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

    # ------------------------------------------------------------------ missions
    def _run_mission(self, spec: str) -> MissionFigures:
        cfg = self.cfg
        with self._http() as c:
            body: dict[str, Any] = {"mission": spec}
            if cfg.allocator:
                body["allocator"] = cfg.allocator
            r = self._request(c, "POST", "/api/missions", json=body)
            if r.status_code != 201:
                raise DemoError(f"creating mission {spec!r} failed: {r.status_code} {r.text}")
            mid = r.json()["id"]
            r = self._request(c, "POST", f"/api/missions/{mid}/start")
            if r.status_code != 200:
                raise DemoError(f"starting mission {mid} failed: {r.status_code} {r.text}")
            t0 = time.time()
            self.say(f"demo: mission {mid} ({spec}) started")
            killed: set[str] = set()
            last_done = -1
            while True:
                time.sleep(0.5)
                self._read_events()
                self._check_alive(allow={f"agent-{k}" for k in killed})
                snap = self._request(c, "GET", f"/api/missions/{mid}").json()
                if snap["done"] != last_done and not cfg.quiet:
                    last_done = snap["done"]
                    self.say(f"demo: {mid} {snap['done']}/{snap['total']} tasks done")
                f = cfg.fault
                if f and f.mission == spec and f.uav not in killed and snap["done"] >= f.after_tasks:
                    victim = next(u for u in self.uavs if u.id == f.uav)
                    self.say(f"demo: fault injection: killing agent {f.uav} (pid {victim.agent.pid})")
                    self.procs.kill(victim.agent)
                    killed.add(f.uav)
                if snap["state"] in ("completed", "aborted"):
                    break
                crashed = [
                    u.id for u in self.uavs if any(e["event"] == "collision" and e["wall"] >= t0 for e in u.events)
                ]
                if crashed:
                    self.say(f"demo: {', '.join(crashed)} crashed; aborting mission {mid}")
                    c.post(f"/api/missions/{mid}/abort")
                    time.sleep(1.0)
                    break
                if (time.time() - t0) * cfg.speed > cfg.mission_timeout_s:
                    c.post(f"/api/missions/{mid}/abort")
                    raise DemoError(f"mission {mid} not over after {cfg.mission_timeout_s:.0f} s: {snap}")
            self._wait_landed(set(killed), t_timeout=60.0)
            self._read_events()
            report = self._request(c, "GET", f"/api/missions/{mid}/report").json()
            map_points = None
            rm = self._request(c, "GET", f"/api/maps/{mid}")
            if rm.status_code == 200:
                map_points = int(rm.json().get("points", 0))
        return self._figures(spec, mid, report, map_points, t0)

    def _wait_landed(self, skip: set[str], t_timeout: float) -> None:
        """Wait until every flying agent reports it is on the ground (after the mission ends)."""
        deadline = time.monotonic() + t_timeout / min(self.cfg.speed, 1.0)
        while time.monotonic() < deadline:
            self._read_events()
            pending = []
            for u in self.uavs:
                if u.id in skip:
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
        """Start everything, fly the missions, stop everything; returns the report.

        Raises:
            DemoError: when a part fails to start or a mission cannot finish (processes are
                stopped first).
        """
        cfg = self.cfg
        report = DemoReport(
            scenario=self.scenario.name,
            uavs=len(self.uavs),
            speed=cfg.speed,
            policy=cfg.policy,
            run_dir=str(self.run_dir),
        )
        t_start = time.time()
        try:
            self._start_server()
            report.url = f"{self.url}/?token={self.operator_token}"
            self.say(f"demo: ground station at {report.url}")
            if not cfg.headless:
                import webbrowser

                webbrowser.open(report.url)
            for u in self.uavs:
                self._start_uav(u)
            self._wait_connected()
            self.say(f"demo: {len(self.uavs)} UAV(s) connected (logs in {self.run_dir})")
            import httpx

            for spec in cfg.missions:
                try:
                    report.missions.append(self._run_mission(spec))
                except httpx.HTTPError as exc:
                    raise DemoError(f"ground station request failed during mission {spec!r}: {exc!r}") from None
                if not report.missions[-1].completed:
                    break  # the next mission would start from a broken state
            self._policy_from_events()
            report.policy = self.policy_used
            report.total_time_s = round(sum(m.duration_s or 0.0 for m in report.missions), 2)
            report.problems = self._problems(report)
            report.notes = [
                f"mission {m.mission_id}: the server reported {m.conflicts_unresolved} path conflict(s) it could not"
                " resolve by holding or rerouting (see its events); no collision followed"
                for m in report.missions
                if m.conflicts_unresolved and not m.collisions
            ]
            report.ok = not report.problems
            if not cfg.headless:
                self.say("demo: missions over; the ground station stays up for inspection. Ctrl-C to stop.")
                while True:
                    time.sleep(1.0)
            return report
        finally:
            self.procs.stop_all()
            (self.run_dir / "report.json").write_text(json.dumps(report.to_json(), indent=2, default=str))
            if not cfg.quiet:
                self.say(f"demo: stopped all processes after {time.time() - t_start:.0f} s wall")

    def _problems(self, report: DemoReport) -> list[str]:
        out = []
        for m in report.missions:
            if not m.completed:
                out.append(f"mission {m.mission_id} ({m.kind}) ended {m.state}")
            if m.collisions:
                out.append(f"mission {m.mission_id}: {m.collisions} collision(s)")
            if m.kind == "delivery" and m.final_landing_gap_s is not None and m.final_landing_gap_s > 1.0:
                out.append(f"mission {m.mission_id}: final landings {m.final_landing_gap_s:.2f} s apart (> 1 s)")
        return out


def parse_fault(text: str) -> Fault:
    """``UAV[@TASKS]`` -> :class:`Fault` (kill UAV's agent after TASKS tasks of the first mission).

    Raises:
        ValueError: for a malformed spec.
    """
    uav, _, n = text.partition("@")
    if not uav:
        raise ValueError(f"fault must be UAV[@TASKS], got {text!r}")
    if n and not n.isdigit():
        raise ValueError(f"fault task count must be a whole number, got {n!r}")
    return Fault(uav=uav, after_tasks=int(n) if n else 2)


def finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)
