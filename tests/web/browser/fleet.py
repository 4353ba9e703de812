"""Scripted drone-link UAVs for browser tests: real websockets, kinematic flight, LiDAR scans.

Each :class:`ScriptedUav` speaks :mod:`coopsar.protocol` to the real server exactly like the
onboard agent: hello, telemetry at 10 Hz, task requests, ``reached`` at every path node,
``ready``/``action_done`` for deliveries, and binary scan frames ray-cast against the
scenario's boxes (points in the body frame, pose in the UAV's odometry frame, whose origin
is its take-off pose, as the server's map builder expects). Flight is kinematic: straight
lines between path nodes at ``speed`` m/s.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import websockets

from coopsar import protocol as proto
from coopsar.geometry import Boxes, raycast
from coopsar.scenario import Scenario

_RAYS_AZ = np.linspace(-np.pi, np.pi, 90, endpoint=False)
_RAYS_EL = np.radians([-30.0, -15.0, 0.0, 15.0, 30.0])


def scan_directions() -> np.ndarray:
    az, el = np.meshgrid(_RAYS_AZ, _RAYS_EL)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


@dataclass
class ScriptedUav:
    """One scripted UAV.

    Attributes:
        uav_id: its id in the scenario.
        token: its drone-link token.
        scenario: the scenario (for the home pose and the scan geometry).
        speed: flight speed, m/s.
    """

    uav_id: str
    token: str
    scenario: Scenario
    speed: float = 2.5
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    landed: bool = True
    received: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    scans_acked: int = 0

    def __post_init__(self) -> None:
        home = self.scenario.uav(self.uav_id).home
        self.home = np.array(home.position, dtype=np.float64)
        self.home_yaw = home.yaw
        self.position = self.home.copy()
        self.yaw = home.yaw
        self.boxes = Boxes.from_scenario(self.scenario)
        self._dirs = scan_directions()
        self._request = 0
        self._seq = 0
        self._held = False

    # -- helpers -------------------------------------------------------------------
    def _telemetry(self) -> str:
        return proto.encode(
            proto.Telemetry(
                t=time.time(),
                position=tuple(float(v) for v in self.position),  # type: ignore[arg-type]
                yaw=self.yaw,
                battery=0.9,
                mode="OFFBOARD" if not self.landed else "LAND",
                armed=not self.landed,
                landed=self.landed,
            )
        )

    def _scan(self) -> bytes:
        ranges = raycast(np.broadcast_to(self.position, self._dirs.shape), self._dirs, self.boxes, max_range=8.0)
        hit = np.isfinite(ranges)
        world = self._dirs[hit] * ranges[hit, None]  # relative to the body, world-aligned
        c, s = math.cos(-self.yaw), math.sin(-self.yaw)
        body = world @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        d = self.position - self.home
        ch, sh = math.cos(-self.home_yaw), math.sin(-self.home_yaw)
        odom = (ch * d[0] - sh * d[1], sh * d[0] + ch * d[1], d[2], self.yaw - self.home_yaw)
        frame = proto.ScanFrame(self.uav_id, self._seq, time.time(), odom, body.astype(np.float32))
        self._seq += 1
        return proto.encode_scan(frame)

    async def _fly(self, ws: websockets.ClientConnection, assignment_id: int, path: list[proto.PathPoint]) -> None:
        self.landed = False
        for point in path[1:] if len(path) > 1 else path:
            target = np.array(point.position, dtype=np.float64)
            while True:
                while self._held:
                    await asyncio.sleep(0.05)
                delta = target - self.position
                dist = float(np.linalg.norm(delta))
                step = self.speed * 0.05
                if dist <= step:
                    self.position = target
                    break
                if math.hypot(delta[0], delta[1]) > 1e-6:
                    self.yaw = math.atan2(delta[1], delta[0])
                self.position = self.position + delta / dist * step
                await asyncio.sleep(0.05)
            await ws.send(proto.encode(proto.Reached(assignment_id=assignment_id, node=point.node)))

    async def _ask(self, ws: websockets.ClientConnection) -> None:
        self._request += 1
        await ws.send(proto.encode(proto.TaskRequest(request_id=self._request)))

    # -- main loop -----------------------------------------------------------------
    async def run(self, url: str, stop: asyncio.Event) -> None:
        async with websockets.connect(f"{url}/ws/uav", max_size=None) as ws:
            await ws.send(
                proto.encode(proto.Hello(uav_id=self.uav_id, token=self.token, version=proto.PROTOCOL_VERSION))
            )
            tasks = [
                asyncio.create_task(self._telemetry_loop(ws, stop)),
                asyncio.create_task(self._scan_loop(ws, stop)),
            ]
            flight: asyncio.Task[None] | None = None
            try:
                while not stop.is_set():
                    try:
                        raw = await asyncio.wait_for(ws.recv(), 0.5)
                    except TimeoutError:
                        continue
                    msg = proto.parse_server_message(raw)
                    self.received.append(msg.type)
                    if isinstance(msg, proto.Welcome):
                        if msg.mission_state == "running":
                            await self._ask(ws)
                    elif isinstance(msg, proto.Assignment | proto.ReturnHome):
                        if flight is not None:
                            flight.cancel()
                        flight = asyncio.create_task(self._follow(ws, msg))
                    elif isinstance(msg, proto.Idle):
                        asyncio.get_running_loop().call_later(
                            min(msg.retry_after_s, 1.0), lambda: asyncio.ensure_future(self._ask(ws))
                        )
                    elif isinstance(msg, proto.Hold):
                        self._held = True
                    elif isinstance(msg, proto.Resume):
                        self._held = False
                    elif isinstance(msg, proto.Land):
                        await self._land(ws, msg)
                    elif isinstance(msg, proto.Abort):
                        if flight is not None:
                            flight.cancel()
                        self.position = np.array([self.position[0], self.position[1], self.home[2]])
                        self.landed = True
                    elif isinstance(msg, proto.Error):
                        self.errors.append(f"{msg.code}: {msg.message}")
                    elif isinstance(msg, proto.ScanAck):
                        self.scans_acked += 1
            finally:
                for t in [*tasks, *([flight] if flight else [])]:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)

    async def _follow(self, ws: websockets.ClientConnection, msg: proto.Assignment | proto.ReturnHome) -> None:
        await asyncio.sleep(getattr(msg, "start_delay_s", 0.0))
        await self._fly(ws, msg.assignment_id, msg.path)
        arrival = getattr(msg, "on_arrival", "finish")
        goal = msg.path[-1].node
        if isinstance(msg, proto.ReturnHome) or arrival == "finish":
            self.landed = True
            return
        if arrival == "ready":
            await ws.send(proto.encode(proto.Ready(assignment_id=msg.assignment_id, node=goal)))
            return
        if arrival == "land":
            self.landed = True
            await asyncio.sleep(min(msg.land_duration_s, 0.5))
            self.landed = False
            await ws.send(proto.encode(proto.ActionDone(assignment_id=msg.assignment_id, node=goal)))
        await self._ask(ws)

    async def _land(self, ws: websockets.ClientConnection, msg: proto.Land) -> None:
        self.landed = True
        if msg.duration_s is not None and msg.assignment_id is not None and msg.node is not None:
            await asyncio.sleep(min(msg.duration_s, 0.5))
            self.landed = False
            await ws.send(proto.encode(proto.ActionDone(assignment_id=msg.assignment_id, node=msg.node)))
            await self._ask(ws)

    async def _telemetry_loop(self, ws: websockets.ClientConnection, stop: asyncio.Event) -> None:
        while not stop.is_set():
            await ws.send(self._telemetry())
            await asyncio.sleep(0.1)

    async def _scan_loop(self, ws: websockets.ClientConnection, stop: asyncio.Event) -> None:
        while not stop.is_set():
            if not self.landed:
                await ws.send(self._scan())
            await asyncio.sleep(0.4)


class Fleet:
    """The scripted UAVs of a scenario, flying in a background thread's event loop."""

    def __init__(self, url: str, scenario: Scenario, tokens: dict[str, str], speed: float = 2.5) -> None:
        self.url = url
        self.uavs = [ScriptedUav(u.id, tokens[u.id], scenario, speed) for u in scenario.uavs]
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="scripted-fleet", daemon=True)
        self.failures: list[BaseException] = []

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._stop = asyncio.Event()

        async def fly(uav: ScriptedUav) -> None:
            while not self._stop.is_set():  # type: ignore[union-attr]
                try:
                    await uav.run(self.url, self._stop)  # type: ignore[arg-type]
                except (OSError, websockets.ConnectionClosed) as exc:
                    self.failures.append(exc)
                    await asyncio.sleep(0.5)

        self._loop.run_until_complete(asyncio.gather(*(fly(u) for u in self.uavs)))

    def set_speed(self, speed: float) -> None:
        """Change every UAV's flight speed (slow flights keep a mission running longer)."""
        for uav in self.uavs:
            uav.speed = speed

    def start(self) -> Fleet:
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=5)
