"""A discrete-event fleet of scripted UAVs that drives a :class:`Mission` in process.

Each UAV obeys the protocol messages the mission returns and flies its node paths at its
cruise speed on a fake clock, so the server's timing predictions and the "flight" agree.
It records what happened (reached nodes, landings, errors) for the tests to check.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

from coopsar import protocol as proto
from gcs.mission.base import Command, Mission, MissionInputError


class FakeClock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@dataclass
class UavLog:
    reached: list[tuple[float, str]] = field(default_factory=list)
    lands: list[proto.Land] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    complete: bool = False
    aborted: bool = False


class ScriptedFleet:
    def __init__(self, mission: Mission, clock: FakeClock) -> None:
        self.mission = mission
        self.clock = clock
        self.queue: list[tuple[float, int, str, str, dict]] = []
        self.seq = 0
        self.log = {u: UavLog() for u in mission.uavs}
        self.current: dict[str, int | None] = dict.fromkeys(mission.uavs)
        self.held: dict[str, bool] = dict.fromkeys(mission.uavs, False)
        self.offline: set[str] = set()
        self.rid = 0

    def at(self, t: float, uav: str, action: str, **kw: object) -> None:
        self.seq += 1
        heapq.heappush(self.queue, (t, self.seq, uav, action, kw))

    def connect_all(self) -> None:
        for u in self.mission.uavs:
            self.mission.set_online(u, True)

    def request(self, uav: str, delay: float = 0.0) -> None:
        self.at(self.clock.t + delay, uav, "request")

    def deliver(self, commands: list[Command]) -> None:
        for uav, msg in commands:
            if uav in self.offline:
                continue
            self.log[uav].messages.append(msg.type)
            self._on(uav, msg)

    def _fly(self, uav: str, aid: int, path: list[proto.PathPoint], speed: float, delay: float) -> float:
        t = self.clock.t + delay
        for prev, nxt in itertools.pairwise(path):
            t += math.dist(prev.position, nxt.position) / speed
            self.at(t, uav, "reached", aid=aid, node=nxt.node)
        if len(path) == 1:
            self.at(t, uav, "reached", aid=aid, node=path[0].node)
        return t

    def _on(self, uav: str, msg: object) -> None:
        if isinstance(msg, proto.Assignment):
            self.current[uav] = msg.assignment_id
            t = self._fly(uav, msg.assignment_id, msg.path, msg.speed, msg.start_delay_s)
            goal = msg.path[-1].node
            if msg.on_arrival == "land":
                self.at(t + msg.land_duration_s, uav, "action_done", aid=msg.assignment_id, node=goal)
            elif msg.on_arrival == "ready":
                self.at(t, uav, "ready", aid=msg.assignment_id, node=goal)
            else:
                self.at(t, uav, "request")
        elif isinstance(msg, proto.ReturnHome):
            self.current[uav] = msg.assignment_id
            self._fly(uav, msg.assignment_id, msg.path, msg.speed, 0.0)
        elif isinstance(msg, proto.Land):
            self.log[uav].lands.append(msg)
            self.at(self.clock.t + (msg.duration_s or 0.0), uav, "action_done", aid=msg.assignment_id, node=msg.node)
        elif isinstance(msg, proto.Idle):
            self.at(self.clock.t + msg.retry_after_s, uav, "request")
        elif isinstance(msg, proto.Hold):
            self.held[uav] = msg.node is None
        elif isinstance(msg, proto.Resume):
            self.held[uav] = False
        elif isinstance(msg, proto.MissionComplete):
            self.log[uav].complete = True
        elif isinstance(msg, proto.Abort):
            self.log[uav].aborted = True

    def step(self) -> bool:
        if not self.queue:
            return False
        t, _s, uav, action, kw = heapq.heappop(self.queue)
        self.clock.t = max(self.clock.t, t)
        if uav in self.offline:
            return True
        if self.held[uav]:
            self.at(self.clock.t + 1.0, uav, action, **kw)
            return True
        aid = kw.get("aid")
        if aid is not None and aid != self.current[uav]:
            return True  # superseded by a newer assignment
        try:
            if action == "request":
                self.rid += 1
                out = self.mission.handle_request(uav, proto.TaskRequest(request_id=self.rid))
            elif action == "reached":
                self.log[uav].reached.append((self.clock.t, kw["node"]))
                out = self.mission.handle_reached(uav, proto.Reached(assignment_id=aid, node=kw["node"]))
            elif action == "ready":
                out = self.mission.handle_ready(uav, proto.Ready(assignment_id=aid, node=kw["node"]))
            elif action == "action_done":
                out = self.mission.handle_action_done(uav, proto.ActionDone(assignment_id=aid, node=kw["node"]))
            else:
                raise AssertionError(action)
        except MissionInputError as exc:
            self.log[uav].errors.append(f"{exc.code}: {exc}")
            return True
        self.deliver(out)
        return True

    def run(self, until: float = 1e9, max_steps: int = 20000) -> None:
        for _ in range(max_steps):
            if not self.queue or self.queue[0][0] > until:
                return
            self.step()
        raise AssertionError("fleet did not settle")
