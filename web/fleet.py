"""Scripted drone-link clients: stand-ins for onboard agents, for integration tests and the benchmark.

A :class:`ScriptedUav` speaks the real protocol over a real websocket. It flies each
assignment node by node in (scaled) time at the assignment's speed, reports every reached
node, lands where told, sends ``ready`` at synchronised goals and obeys hold, resume, land,
return_home and abort. It reconnects after a lost link and carries on from the node it
last reached, as an onboard agent would after a ground-station restart. With
``scan_hz > 0`` it also streams synthetic LiDAR scans (random points around it, a fresh
cloud per ``seq``), keeps each until its ``scan_ack`` and re-sends the unacknowledged
ones after a reconnect, as :class:`agents.link.GcsLink` does.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import websockets
from pydantic import BaseModel
from websockets.asyncio.client import ClientConnection

from coopsar import protocol as proto


@dataclass
class Received:
    """A message as the UAV got it: wall time of arrival and the parsed message."""

    t: float
    msg: Any


@dataclass
class UavScript:
    """Behaviour knobs of a scripted UAV.

    Attributes:
        time_scale: the server's mission clock rate (flight and landing times divide by it).
        telemetry_hz: telemetry rate while connected (0: none).
        reconnect: reconnect after the link drops (until stopped).
        start_node: the node the UAV starts at (its home node, normally).
        scan_hz: synthetic scans per second of wall time while connected and flying (0: none).
        scan_points: points per synthetic scan.
    """

    time_scale: float = 1.0
    telemetry_hz: float = 5.0
    reconnect: bool = True
    start_node: str | None = None
    battery: float = 1.0
    scan_hz: float = 0.0
    scan_points: int = 200


@dataclass
class ScriptedUav:
    """One simulated airframe on the drone link (see the module docstring)."""

    url: str
    uav_id: str
    token: str
    position: tuple[float, float, float]
    script: UavScript = field(default_factory=UavScript)
    node: str | None = None
    received: list[Received] = field(default_factory=list)
    errors: list[proto.Error] = field(default_factory=list)
    reached: list[tuple[float, str]] = field(default_factory=list)
    complete: asyncio.Event = field(default_factory=asyncio.Event)
    connected: asyncio.Event = field(default_factory=asyncio.Event)
    welcomes: int = 0
    scans_sent: int = 0
    scans_acked: set[int] = field(default_factory=set)
    scan_duplicates: int = 0
    scanning: bool = True

    def __post_init__(self) -> None:
        self.node = self.node or self.script.start_node
        self._ws: ClientConnection | None = None
        self._flight: asyncio.Task[None] | None = None
        self._unheld = asyncio.Event()
        self._unheld.set()
        self._current: int | None = None
        self._rid = 0
        self._stop = asyncio.Event()
        self._landed = True
        self._speed = (0.0, 0.0, 0.0)
        self._tasks: set[asyncio.Task[None]] = set()
        self._scan_pending: dict[int, bytes] = {}
        self._scan_seq = time.time_ns() // 1000
        self._origin = self.position

    # ------------------------------------------------------------------ plumbing
    async def send(self, msg: BaseModel) -> None:
        if self._ws is not None:
            with contextlib.suppress(websockets.ConnectionClosed):
                await self._ws.send(proto.encode(msg))

    async def stop(self) -> None:
        """Close the link and do not reconnect."""
        self._stop.set()
        if self._ws is not None:
            await self._ws.close()

    async def run(self) -> None:
        """Connect (and reconnect) until :meth:`stop`."""
        while not self._stop.is_set():
            try:
                async with websockets.connect(self.url, max_size=None, open_timeout=5) as ws:
                    self._ws = ws
                    await self._session(ws)
            except (OSError, websockets.InvalidHandshake, websockets.ConnectionClosed, TimeoutError):
                pass
            finally:
                self._ws = None
                self.connected.clear()
                if self._flight is not None:
                    self._flight.cancel()
            if not self.script.reconnect or self._stop.is_set():
                return
            await asyncio.sleep(0.2)

    async def _session(self, ws: ClientConnection) -> None:
        await ws.send(proto.encode(proto.Hello(uav_id=self.uav_id, token=self.token, version=proto.PROTOCOL_VERSION)))
        first = proto.parse_server_message(await ws.recv())
        self.received.append(Received(time.time(), first))
        if isinstance(first, proto.Error):
            self.errors.append(first)
            self._stop.set()
            return
        assert isinstance(first, proto.Welcome)
        self.welcomes += 1
        self.connected.set()
        telemetry = asyncio.create_task(self._telemetry()) if self.script.telemetry_hz > 0 else None
        scanner = asyncio.create_task(self._scanner(ws)) if self.script.scan_hz > 0 else None
        try:
            for data in list(self._scan_pending.values()):  # re-send what the last link left unacknowledged
                await ws.send(data)
            await self._on_welcome(first)
            async for raw in ws:
                if isinstance(raw, bytes):
                    continue
                msg = proto.parse_server_message(raw)
                self.received.append(Received(time.time(), msg))
                await self._on(msg)
        finally:
            for t in (telemetry, scanner):
                if t is not None:
                    t.cancel()

    @property
    def scans_pending(self) -> int:
        """Synthetic scans sent or queued and not yet acknowledged."""
        return len(self._scan_pending)

    def _scan(self) -> bytes:
        seq = self._scan_seq
        self._scan_seq += 1
        rng = np.random.default_rng(seq)
        pts = rng.uniform((-4.0, -4.0, -1.0), (4.0, 4.0, 1.0), (self.script.scan_points, 3)).astype(np.float32)
        x, y, z = (a - b for a, b in zip(self.position, self._origin, strict=True))
        data = proto.encode_scan(proto.ScanFrame(self.uav_id, seq, time.time(), (x, y, z, 0.0), pts))
        self._scan_pending[seq] = data
        return data

    async def _scanner(self, ws: ClientConnection) -> None:
        while True:
            await asyncio.sleep(1.0 / self.script.scan_hz)
            if self.scanning and not self._landed:
                data = self._scan()
                self.scans_sent += 1
                with contextlib.suppress(websockets.ConnectionClosed):
                    await ws.send(data)

    async def _telemetry(self) -> None:
        period = 1.0 / self.script.telemetry_hz
        while True:
            await self.send(
                proto.Telemetry(
                    t=time.time(),
                    position=self.position,
                    velocity=self._speed,
                    battery=self.script.battery,
                    mode="OFFBOARD",
                    armed=not self._landed,
                    landed=self._landed,
                    node=self.node,
                )
            )
            await asyncio.sleep(period)

    async def request(self) -> None:
        self._rid += 1
        await self.send(proto.TaskRequest(request_id=self._rid, node=self.node))

    # ------------------------------------------------------------------ behaviour
    async def _on_welcome(self, w: proto.Welcome) -> None:
        if w.assignment is not None:
            self._start(w.assignment, resume=True)
        elif w.mission_state in ("running", "paused"):
            await self.request()

    def _start(self, a: proto.Assignment | proto.ReturnHome, resume: bool = False) -> None:
        if self._flight is not None:
            self._flight.cancel()
        self._current = a.assignment_id
        self._unheld.set()
        self._flight = asyncio.create_task(self._fly(a, resume))

    async def _on(self, msg: Any) -> None:
        if isinstance(msg, proto.ScanAck):
            if self._scan_pending.pop(msg.seq, None) is not None:
                self.scans_acked.add(msg.seq)
                self.scan_duplicates += msg.duplicate
        elif isinstance(msg, proto.Assignment | proto.ReturnHome):
            if msg.assignment_id != self._current or self._flight is None or self._flight.done():
                self._start(msg)
        elif isinstance(msg, proto.Idle):
            self._later(msg.retry_after_s / self.script.time_scale, self.request)
        elif isinstance(msg, proto.Hold):
            self._unheld.clear()
        elif isinstance(msg, proto.Resume):
            self._unheld.set()
        elif isinstance(msg, proto.Land):
            self._unheld.set()
            if msg.assignment_id is not None and msg.assignment_id == self._current:
                self._later(0.0, lambda: self._land_then_report(msg))
            else:
                self._landed = True
        elif isinstance(msg, proto.MissionComplete | proto.Abort):
            self._landed = True
            self.complete.set()
        elif isinstance(msg, proto.Error):
            self.errors.append(msg)

    def _later(self, delay: float, fn: Any) -> None:
        async def go() -> None:
            await asyncio.sleep(delay)
            await fn()

        self._tasks.add(t := asyncio.create_task(go()))
        t.add_done_callback(self._tasks.discard)

    async def _land_then_report(self, msg: proto.Land) -> None:
        self._landed = True
        await asyncio.sleep((msg.duration_s or 0.0) / self.script.time_scale)
        self._landed = False
        await self.send(proto.ActionDone(assignment_id=msg.assignment_id or 0, node=msg.node or self.node or ""))

    async def _fly(self, a: proto.Assignment | proto.ReturnHome, resume: bool) -> None:
        path = list(a.path)
        if resume and self.node in [p.node for p in path]:
            path = path[[p.node for p in path].index(self.node) :]
        delay = a.start_delay_s if isinstance(a, proto.Assignment) and not resume else 0.0
        if delay:
            await asyncio.sleep(delay / self.script.time_scale)
        self._landed = False
        if len(path) == 1 or (resume and self.node == path[-1].node):
            await self._report(a.assignment_id, path[-1])
        for nxt in path[1:]:
            await self._unheld.wait()
            dist = math.dist(self.position, nxt.position)
            await asyncio.sleep(dist / a.speed / self.script.time_scale)
            await self._report(a.assignment_id, nxt)
        if isinstance(a, proto.ReturnHome):
            return
        goal = path[-1].node
        if a.on_arrival == "land":
            self._landed = True
            await asyncio.sleep(a.land_duration_s / self.script.time_scale)
            self._landed = False
            await self.send(proto.ActionDone(assignment_id=a.assignment_id, node=goal))
        elif a.on_arrival == "ready":
            await self.send(proto.Ready(assignment_id=a.assignment_id, node=goal))
        else:
            await self.request()

    async def _report(self, aid: int, p: proto.PathPoint) -> None:
        self.position, self.node = p.position, p.node
        self.reached.append((time.time(), p.node))
        await self.send(proto.Reached(assignment_id=aid, node=p.node))


def land_messages(uavs: list[ScriptedUav]) -> list[tuple[str, float, proto.Land]]:
    """Every land command received: (uav, wall time, message)."""
    return [(u.uav_id, r.t, r.msg) for u in uavs for r in u.received if isinstance(r.msg, proto.Land)]


def summary(uav: ScriptedUav) -> dict[str, Any]:
    """Counts of message types received, for logs."""
    counts: dict[str, int] = {}
    for r in uav.received:
        counts[r.msg.type] = counts.get(r.msg.type, 0) + 1
    return {"uav": uav.uav_id, "received": counts, "errors": [e.message for e in uav.errors], "node": uav.node}


def to_json(uavs: list[ScriptedUav]) -> str:
    return json.dumps([summary(u) for u in uavs])
