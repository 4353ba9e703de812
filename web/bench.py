"""``coopsar bench server``: drone-link load test of the real server on loopback.

For each fleet size the benchmark generates a scenario with that many UAVs (and twice as
many task nodes), starts ``coopsar serve`` in its own process, connects one websocket per
UAV from this process and, for ``--duration`` seconds, has every UAV send telemetry at
``--rate`` Hz and a task request every ``--request-period`` seconds. Assignments are
"flown" at once (every node reported reached), so requests keep exercising allocation and
conflict checks; when a mapping mission completes the benchmark starts the next one.

It reports the task-request round trip (p50, p99, max; assignments separately), the
message rate the server actually received against the offered rate, and the mission count.

``--plan-every S --plan-size NxM`` adds planning load: every ``S`` seconds the benchmark
asks the server's planner worker (``POST /api/planner/probe``, the worker missions on
``auto`` use) for a plan of a random ``N x M`` problem with ``--plan-deadline``; each fleet
size then runs twice, without and with that load, so the two rows compare the drone-link
round trip side by side (the event-loop stall planning causes, if any).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

from coopsar import protocol as proto
from coopsar.generate import GeneratorConfig, generate_scenario
from coopsar.scenario import dump_scenario

TARGET_P99_MS = 20.0
OPERATOR = "bench-operator-token"


@dataclass
class RunResult:
    """Figures of one fleet size."""

    uavs: int
    duration_s: float
    offered_msg_s: float
    sent_msg_s: float
    received_msg_s: float
    held_ratio: float
    requests: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    assign_requests: int
    assign_p50_ms: float
    assign_p99_ms: float
    missions_completed: int
    link_errors: int
    unanswered: int
    server_handling_ms: dict[str, Any] = field(default_factory=dict)
    plan: str = "none"
    plans: int = 0
    plan_statuses: dict[str, int] = field(default_factory=dict)
    plan_waited_p50_s: float | None = None
    error: str | None = None
    latencies_ms: list[float] = field(default_factory=list, repr=False)
    # --dashboards K (web/bench_dashboards.py): frames the K events websockets and the scene read.
    dashboards: int = 0
    dashboard_events_msg_s: float = 0.0
    scene_msg_s: float = 0.0
    dashboard_errors: list[str] = field(default_factory=list)


class _Server:
    def __init__(self, config: Path) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        cmd = [sys.executable, "-m", "coopsar", "serve", "--config", str(config), "--port", "0"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        self.port = 0
        self.stats: dict[str, Any] = {}
        self.lines: list[str] = []
        ready = threading.Event()

        def pump() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                self.lines.append(line.rstrip())
                m = re.search(r"listening on http://[\d.]+:(\d+)", line)
                if m:
                    self.port = int(m.group(1))
                    ready.set()

        threading.Thread(target=pump, daemon=True).start()
        if not ready.wait(120):
            self.stop()
            raise RuntimeError("server did not start:\n" + "\n".join(self.lines[-20:]))
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}", headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=30
        )
        for _ in range(300):
            with contextlib.suppress(httpx.HTTPError):
                if self.http.get("/api/health").status_code == 200:
                    return
            time.sleep(0.1)
        raise RuntimeError("server not healthy")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _spot(index: int, count: int, lo: tuple[float, ...], hi: tuple[float, ...]) -> tuple[float, float, float]:
    """Where a simulated UAV reports itself: spread on a grid over the arena, as a real fleet is
    (all at one point, the separation guard would hold every one of them)."""
    cols = max(1, math.ceil(math.sqrt(count)))
    dx, dy = (hi[0] - lo[0]) / (cols + 1), (hi[1] - lo[1]) / (cols + 1)
    return (lo[0] + dx * (1 + index % cols), lo[1] + dy * (1 + index // cols), 1.0)


class _Uav:
    def __init__(
        self,
        uav_id: str,
        token: str,
        rate: float,
        period: float,
        stop: asyncio.Event,
        position: tuple[float, float, float],
    ) -> None:
        self.uav_id, self.token, self.rate, self.period, self.stop = uav_id, token, rate, period, stop
        self.position = position
        self.sent = 0
        self.latencies: list[tuple[float, str]] = []
        self.errors = 0
        self._pending: dict[int, float] = {}
        self._flown: set[int] = set()
        self._rid = 0
        self.measuring = False

    async def run(self, url: str, connected: asyncio.Event, count: list[int], n: int) -> None:
        async with websockets.connect(url, max_size=None, open_timeout=30) as ws:
            hello = proto.Hello(uav_id=self.uav_id, token=self.token, version=proto.PROTOCOL_VERSION)
            await ws.send(proto.encode(hello))
            first = proto.parse_server_message(await ws.recv())
            if not isinstance(first, proto.Welcome):
                raise RuntimeError(f"{self.uav_id} refused: {first}")
            count[0] += 1
            if count[0] == n:
                connected.set()
            await connected.wait()
            tasks = [asyncio.create_task(self._telemetry(ws)), asyncio.create_task(self._requests(ws))]
            try:
                async for raw in ws:
                    if isinstance(raw, str):
                        await self._on(ws, proto.parse_server_message(raw))
                    if self.stop.is_set():
                        break
            finally:
                for t in tasks:
                    t.cancel()

    async def _telemetry(self, ws: websockets.ClientConnection) -> None:
        period = 1.0 / self.rate
        nxt = time.perf_counter()
        msg_t = 0.0
        while not self.stop.is_set():
            msg_t += period
            await ws.send(proto.encode(proto.Telemetry(t=msg_t, position=self.position, battery=0.9, landed=False)))
            if self.measuring:
                self.sent += 1
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.perf_counter()))

    async def _requests(self, ws: websockets.ClientConnection) -> None:
        await asyncio.sleep(np.random.default_rng(hash(self.uav_id) % 2**32).uniform(0, self.period))
        while not self.stop.is_set():
            self._rid += 1
            self._pending[self._rid] = time.perf_counter()
            await ws.send(proto.encode(proto.TaskRequest(request_id=self._rid)))
            if self.measuring:
                self.sent += 1
            await asyncio.sleep(self.period)

    def _answer(self, rid: int, kind: str) -> None:
        t0 = self._pending.pop(rid, None)
        if t0 is not None and self.measuring:
            self.latencies.append(((time.perf_counter() - t0) * 1000.0, kind))

    def unanswered(self, older_than: float = 1.0) -> int:
        now = time.perf_counter()
        return sum(1 for t in self._pending.values() if now - t > older_than)

    async def _on(self, ws: websockets.ClientConnection, msg: Any) -> None:
        if isinstance(msg, proto.Assignment | proto.ReturnHome):
            if msg.request_id is not None:
                self._answer(msg.request_id, "assignment" if isinstance(msg, proto.Assignment) else "return")
            if msg.assignment_id in self._flown:
                return  # a resend of one already flown
            self._flown.add(msg.assignment_id)
            for p in msg.path[1:] or msg.path:
                await ws.send(proto.encode(proto.Reached(assignment_id=msg.assignment_id, node=p.node)))
                if self.measuring:
                    self.sent += 1
        elif isinstance(msg, proto.Idle):
            self._answer(msg.request_id, "idle")
        elif isinstance(msg, proto.MissionComplete):
            self._flown.clear()  # assignment ids start again in the next mission
            if msg.request_id is not None:
                self._answer(msg.request_id, "complete")
        elif isinstance(msg, proto.Error):
            self.errors += 1


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _received(server: _Server) -> int:
    return sum((u.get("link") or {}).get("received", 0) for u in server.http.get("/api/uavs").json())


@dataclass(frozen=True)
class PlanLoad:
    """Planning load during a run: a ``uavs x tasks`` plan with ``deadline_s`` every ``every_s`` seconds."""

    every_s: float
    uavs: int
    tasks: int
    deadline_s: float

    @property
    def label(self) -> str:
        return f"{self.uavs}x{self.tasks} every {self.every_s:g} s ({self.deadline_s:g} s)"

    @classmethod
    def parse(cls, every_s: float, size: str, deadline_s: float) -> PlanLoad | None:
        """From the CLI options; None when ``every_s`` is 0.

        Raises:
            ValueError: a size that is not ``NxM`` with positive integers, or a bad period/deadline.
        """
        if every_s == 0:
            return None
        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", size)
        if m is None or int(m.group(1)) < 1 or int(m.group(2)) < 1:
            raise ValueError(f"--plan-size must be UAVSxTASKS such as 5x50, got {size!r}")
        if not every_s > 0 or not deadline_s > 0:
            raise ValueError(f"--plan-every and --plan-deadline must be positive, got {every_s}, {deadline_s}")
        return cls(every_s, int(m.group(1)), int(m.group(2)), deadline_s)

    def body(self, seed: int, wait_ready_s: float = 0.0) -> dict[str, Any]:
        return {
            "uavs": self.uavs,
            "tasks": self.tasks,
            "deadline_s": self.deadline_s,
            "seed": seed,
            "wait_ready_s": wait_ready_s,
        }


async def _plan_loop(server: _Server, load: PlanLoad, stop: asyncio.Event, out: list[dict[str, Any]]) -> None:
    """Ask for a plan every ``load.every_s`` seconds until ``stop`` (answers go to ``out``)."""
    seed = 1
    while not stop.is_set():
        t = time.perf_counter()
        r = await asyncio.to_thread(server.http.post, "/api/planner/probe", json=load.body(seed))
        out.append(r.json() if r.status_code == 200 else {"status": f"http {r.status_code}"})
        seed += 1
        await asyncio.sleep(max(0.0, load.every_s - (time.perf_counter() - t)))


async def _drive(
    server: _Server,
    uavs: list[_Uav],
    duration: float,
    warmup: float,
    load: PlanLoad | None = None,
    dashboards: Any = None,
) -> tuple[float, int, int, list[dict[str, Any]]]:
    if dashboards is not None:
        await dashboards.open()
    stop = asyncio.Event()
    for u in uavs:
        u.stop = stop
    connected = asyncio.Event()
    count = [0]
    url = f"ws://127.0.0.1:{server.port}/ws/uav"
    runs = [asyncio.create_task(u.run(url, connected, count, len(uavs))) for u in uavs]
    await asyncio.wait_for(connected.wait(), 120)
    missions = 0

    def new_mission() -> str:
        mid = server.http.post("/api/missions", json={"mission": "mapping", "allocator": "greedy"}).json()["id"]
        server.http.post(f"/api/missions/{mid}/start")
        return mid

    mid = await asyncio.to_thread(new_mission)
    plans: list[dict[str, Any]] = []
    planning: asyncio.Task[None] | None = None
    if load is not None:  # start the worker (it loads the GAT) before measuring
        r = await asyncio.to_thread(server.http.post, "/api/planner/probe", json=load.body(0, wait_ready_s=180.0))
        if r.status_code != 200 or r.json()["status"] == "not_ready":
            raise RuntimeError(f"planner worker not ready: {r.status_code} {r.text[:200]}")
    await asyncio.sleep(warmup)
    for u in uavs:
        u.measuring = True
    if load is not None:
        planning = asyncio.create_task(_plan_loop(server, load, stop, plans))
    if dashboards is not None:
        dashboards.measuring = True
    r0 = await asyncio.to_thread(_received, server)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < duration:
        await asyncio.sleep(0.25)
        state = (await asyncio.to_thread(server.http.get, f"/api/missions/{mid}")).json()["state"]
        if state == "completed":
            missions += 1
            mid = await asyncio.to_thread(new_mission)
    for u in uavs:
        u.measuring = False
    if dashboards is not None:
        dashboards.measuring = False
    elapsed = time.perf_counter() - t0
    r1 = await asyncio.to_thread(_received, server)
    server.stats = (await asyncio.to_thread(server.http.get, "/api/stats")).json()
    stop.set()
    if planning is not None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(planning, 30)
    for t in runs:
        t.cancel()
    await asyncio.gather(*runs, return_exceptions=True)
    if dashboards is not None:
        await dashboards.close()
    return elapsed, r1 - r0, missions, plans


def run_fleet(
    n: int,
    duration: float,
    rate: float,
    period: float,
    workdir: Path,
    log: Any = None,
    load: PlanLoad | None = None,
    dashboards: int = 0,
) -> RunResult:
    """Benchmark one fleet size (see the module docstring); ``load`` adds planning requests,
    ``dashboards`` open event feeds and a scene (web/bench_dashboards.py)."""
    if log:
        log(f"generating a scenario with {n} UAVs and {2 * n} tasks")
    scenario = generate_scenario(7, GeneratorConfig(n_uavs=n, n_tasks=2 * n, n_walls=2, n_obstacles=4))
    scen_path = workdir / f"bench_{n}.json"
    dump_scenario(scenario, scen_path)
    tokens = {u.id: f"link-{u.id}-token" for u in scenario.uavs}
    cfg = {
        "scenario": str(scen_path),
        "db": str(workdir / f"bench_{n}.db"),
        "data_dir": str(workdir / "data"),
        "operator_tokens": [OPERATOR],
        "viewer_tokens": ["bench-viewer-token"],
        "uav_tokens": tokens,
        "mavlink_port": 0,
        "default_allocator": "greedy",
        "link_timeout_s": 30.0,
    }
    cfg_path = workdir / f"bench_{n}.settings.json"
    cfg_path.write_text(json.dumps(cfg))
    if log:
        log(f"starting the server for {n} UAVs")
    server = _Server(cfg_path)
    arena = scenario.arena
    uavs = [
        _Uav(u.id, tokens[u.id], rate, period, asyncio.Event(), _spot(i, n, arena.min, arena.max))
        for i, u in enumerate(scenario.uavs)
    ]
    from web.bench_dashboards import Dashboards

    boards = Dashboards(dashboards, f"http://127.0.0.1:{server.port}", OPERATOR) if dashboards else None
    error = None
    plans: list[dict[str, Any]] = []
    try:
        if log:
            log(f"driving {n} links for {duration:.0f} s" + (f", planning {load.label}" if load else ""))
        elapsed, received, missions, plans = asyncio.run(_drive(server, uavs, duration, 2.0, load, dashboards=boards))
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        elapsed, received, missions = duration, 0, 0
        if log:
            log(f"{n} UAVs: run failed ({error})")
    finally:
        server.stop()
    lat = [ms for u in uavs for ms, _ in u.latencies]
    assign = [ms for u in uavs for ms, k in u.latencies if k == "assignment"]
    offered = n * (rate + 1.0 / period)
    sent = sum(u.sent for u in uavs) / elapsed
    statuses: dict[str, int] = {}
    for p in plans:
        statuses[str(p.get("status"))] = statuses.get(str(p.get("status")), 0) + 1
    waited = [float(p["waited_s"]) for p in plans if p.get("waited_s") is not None]
    return RunResult(
        uavs=n,
        duration_s=round(elapsed, 2),
        offered_msg_s=round(offered, 1),
        sent_msg_s=round(sent, 1),
        received_msg_s=round(received / elapsed, 1),
        held_ratio=round(received / max(sum(u.sent for u in uavs), 1), 3),
        requests=len(lat),
        p50_ms=round(_percentile(lat, 50), 2),
        p99_ms=round(_percentile(lat, 99), 2),
        max_ms=round(max(lat, default=float("nan")), 2),
        assign_requests=len(assign),
        assign_p50_ms=round(_percentile(assign, 50), 2),
        assign_p99_ms=round(_percentile(assign, 99), 2),
        missions_completed=missions,
        link_errors=sum(u.errors for u in uavs),
        unanswered=sum(u.unanswered() for u in uavs),
        server_handling_ms=server.stats.get("handling_ms", {}),
        plan=load.label if load is not None else "none",
        plans=len(plans),
        plan_statuses=statuses,
        plan_waited_p50_s=round(_percentile(waited, 50), 3) if waited else None,
        error=error,
        latencies_ms=lat,
        dashboards=dashboards,
        dashboard_events_msg_s=round(sum(boards.counts.events_frames) / elapsed, 1) if boards else 0.0,
        scene_msg_s=round(boards.counts.scene_frames / elapsed, 1) if boards else 0.0,
        dashboard_errors=list(boards.counts.errors) if boards else [],
    )


def main(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in str(args.uavs).split(",") if s.strip()]
    if getattr(args, "dashboards", 0) < 0:
        print(f"--dashboards must be 0 or more, got {args.dashboards}", file=sys.stderr)
        return 2
    say = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    load = PlanLoad.parse(getattr(args, "plan_every", 0.0), getattr(args, "plan_size", "5x50"), args.plan_deadline)
    results = []
    with tempfile.TemporaryDirectory(prefix="coopsar-bench-") as tmp:
        for n in sizes:
            for lo in (None, load) if load is not None else (None,):
                work = Path(tmp) / f"{n}-{'plan' if lo else 'base'}"
                work.mkdir()
                results.append(
                    run_fleet(
                        n, args.duration, args.rate, args.request_period, work, say, lo, getattr(args, "dashboards", 0)
                    )
                )
    rows = [{k: v for k, v in asdict(r).items() if k != "latencies_ms"} for r in results]
    at20 = next((r for r in reversed(results) if r.uavs == 20), None)
    out = {
        "benchmark": "server",
        "rate_hz": args.rate,
        "request_period_s": args.request_period,
        "dashboards": getattr(args, "dashboards", 0),
        "target_p99_ms_at_20": TARGET_P99_MS,
        "target_met": None if at20 is None else bool(at20.p99_ms <= TARGET_P99_MS),
        "plan_load": load.label if load is not None else None,
        "runs": rows,
    }
    if len(results) >= 2 and load is None:
        a, b = results[0], results[-1]
        out["ratios"] = {
            f"p99_{b.uavs}_over_{a.uavs}": round(b.p99_ms / a.p99_ms, 2) if a.p99_ms else None,
            f"received_{b.uavs}_over_{a.uavs}": round(b.received_msg_s / a.received_msg_s, 2)
            if a.received_msg_s
            else None,
        }
    if args.json:
        print(json.dumps(out))
        return 0
    cols = [
        "uavs",
        "plan",
        "offered_msg_s",
        "received_msg_s",
        "held_ratio",
        "requests",
        "p50_ms",
        "p99_ms",
        "max_ms",
        "assign_requests",
        "assign_p99_ms",
        "missions_completed",
        "unanswered",
        "srv_request_ms",
    ]
    if load is not None:
        cols += ["plans", "plan_waited_p50_s"]
    if getattr(args, "dashboards", 0):
        cols += ["dashboards", "dashboard_events_msg_s", "scene_msg_s"]
    for r in rows:
        r["srv_request_ms"] = r["server_handling_ms"].get("task_request", {}).get("mean")
    for r in rows:
        r["plan"] = "none" if r["plan"] == "none" else f"{load.uavs}x{load.tasks}"  # type: ignore[union-attr]
    print(" ".join(f"{c:>15}" for c in cols))
    for r in rows:
        print(" ".join(f"{r[c]!s:>15}" for c in cols))
        if r["error"]:
            print(f"  {r['uavs']} UAVs: {r['error']}")
        if r["plan_statuses"]:
            print(f"  plan statuses: {r['plan_statuses']}")
    if load is not None:
        print(f"plan load: {load.label}, on the server's planner worker")
    print("srv_request_ms: mean server-side handling time of a task request (the rest of the latency is queueing)")
    if at20 is not None:
        verdict = "met" if out["target_met"] else "MISSED"
        what = f" while planning {load.label}" if load is not None else ""
        print(f"target p99 <= {TARGET_P99_MS:.0f} ms at 20 UAVs{what}: {verdict} ({at20.p99_ms} ms)")
    for k, v in out.get("ratios", {}).items():
        print(f"{k}: {v}")
    return 0
