"""The onboard loop end to end over its real links: MAVLink (UDP) to a kinematic vehicle and a websocket GCS.

The vehicle is the PX4-like peer of ``mavlink_peer``; perception comes from a sensor source
that reads the peer's true state in an empty room (floor at z = 0, no obstacles), so these
tests exercise the loop's protocol and phase logic, not obstacle avoidance (that is the
SITL end-to-end test's job).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pydantic import BaseModel

from agents.autopilot import Autopilot, AutopilotConfig
from agents.blocked import BlockedConfig
from agents.guidance.policy import ApfPolicy
from agents.link import GcsLink, LinkConfig
from agents.loop import EventLog, LoopConfig, OnboardLoop, Phase
from agents.safety import SafetyConfig, SafetyLayer
from agents.sensors import SensorFrame
from coopsar import protocol as P
from coopsar.frames import ned_to_enu, yaw_ned_to_enu
from tests.agents.mavlink_peer import HOLD, OFFBOARD, MavlinkPeer
from tests.agents.ws_server import ScriptedServer

pytestmark = pytest.mark.integration


SCALE = 3.0
"""Vehicle seconds per wall second in these tests (peer, sensors and loop agree)."""


class PeerSensors:
    """Ground-truth sensors of the kinematic peer in an empty room."""

    def __init__(self, peer: MavlinkPeer, down_shape: tuple[int, int] = (4, 4)) -> None:
        self.peer = peer
        self.down_shape = down_shape
        self.t0 = time.monotonic()
        self.last = 0.0

    def read(self, timeout_s: float) -> SensorFrame | None:
        now = time.monotonic()
        if now - self.last < 0.01:
            time.sleep(min(timeout_s, 0.01))
            now = time.monotonic()
        self.last = now
        p = ned_to_enu(self.peer.ned)
        h = max(float(p[2]), 0.0)
        return SensorFrame(
            t=(now - self.t0) * SCALE,
            slam_pose=(float(p[0]), float(p[1]), float(p[2]), yaw_ned_to_enu(self.peer.yaw)),
            depth=np.full((24, 32), np.inf, np.float32),
            scan=np.full(72, np.inf),
            down_depth=np.full(self.down_shape, h if h > 0.05 else 0.05, np.float32),
            imu_vz=-float(self.peer.vel[2]),
            cloud=np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32),
        )

    def close(self) -> None:
        pass


class PacedSensors(PeerSensors):
    """A camera at the loop's rate: every read waits out the whole period for its frame."""

    def read(self, timeout_s: float) -> SensorFrame | None:
        time.sleep(timeout_s)
        return super().read(0.0)


class RangeAltitude:
    """Stand-in altitude source for the empty room: height above the floor at z = 0."""

    def update(
        self, depth_m: np.ndarray, imu_vz: float, t: float, attitude: object = None, imu_dz: object = None
    ) -> float:
        return float(np.median(depth_m)) if float(np.median(depth_m)) > 0.06 else 0.0


def pp(node: str, x: float, y: float, z: float) -> P.PathPoint:
    return P.PathPoint(node=node, position=(x, y, z))


class CoastingAltitude:
    """An altitude filter's behaviour on the floor: below the camera's minimum range it coasts on
    the (biased) IMU; above it, it measures. Its first update stalls like a numba compile."""

    def __init__(self, first_update_s: float, imu_bias: float = 0.3) -> None:
        self.first_update_s = first_update_s
        self.imu_bias = imu_bias
        self.z = 0.0
        self.t: float | None = None
        self.calls = 0

    def update(
        self, depth_m: np.ndarray, imu_vz: float, t: float, attitude: object = None, imu_dz: object = None
    ) -> float:
        self.calls += 1
        if self.calls == 1:
            time.sleep(self.first_update_s)
        dt = 0.0 if self.t is None else t - self.t
        self.t = t
        h = float(np.median(depth_m))
        self.z = h if h > 0.06 else self.z + (imu_vz + self.imu_bias) * dt
        return self.z

    def rest(self, t: float) -> float:
        self.t, self.z = t, 0.0
        return self.z


class Rig:
    def __init__(
        self,
        link_loss_timeout_s: float = 20.0,
        blocked_after_s: float = 10.0,
        safety: SafetyLayer | None = None,
        altitude: object | None = None,
        welcome_assignment: P.Assignment | None = None,
        sensors: type[PeerSensors] | None = None,
    ) -> None:
        self.server = ScriptedServer()
        # set before the link starts: its first hello may be answered at once
        self.server.welcome_assignment = welcome_assignment
        self.ap = Autopilot(AutopilotConfig(address="udpin:127.0.0.1:0", command_timeout_s=1.0, time_scale=SCALE))
        self.peer = MavlinkPeer(self.ap.conn.port.getsockname()[1], time_scale=SCALE)
        self.ap.connect(5)
        self.link = GcsLink(LinkConfig(url=self.server.url, uav_id="uav1", token="secret", backoff_max_s=0.3)).start()
        self.events = EventLog("uav1", stream=open("/dev/null", "w"))  # noqa: SIM115
        cfg = LoopConfig(
            uav_id="uav1",
            rate_hz=15,
            time_scale=SCALE,
            link_loss_timeout_s=link_loss_timeout_s,
            blocked=BlockedConfig(after_s=blocked_after_s),
        )
        self.loop = OnboardLoop(
            cfg,
            self.ap,
            self.link,
            (sensors or PeerSensors)(self.peer, (60, 106) if safety is not None else (4, 4)),
            ApfPolicy(),
            safety or SafetyLayer(),
            altitude or RangeAltitude(),
            self.events,
        )
        self.thread = threading.Thread(target=self.loop.run, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.loop.stop()
        self.thread.join(5)
        self.link.close()
        self.ap.close()
        self.peer.close()
        self.server.close()

    def kinds(self) -> list[str]:
        return [e["event"] for e in self.events.events]


class FirstRequest:
    """Answers the agent's first task request, whatever its id, with ``answer`` (then nothing).

    The rig's loop runs from its constructor, before a test sets its reply: on a loaded
    machine the first request can go out before that and stay unanswered, and a reply keyed
    on ``request_id == 1`` would then never answer the retry (seen in the parallel suite).
    """

    def __init__(self, *answer: BaseModel) -> None:
        self.answer = answer
        self.sent = False

    def __call__(self, msg: BaseModel) -> list[BaseModel]:
        if not isinstance(msg, P.TaskRequest) or self.sent:
            return []
        self.sent = True
        return [m.model_copy(update={"request_id": msg.request_id}) for m in self.answer]


def wait(cond, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_task_then_synchronised_delivery_then_return_home(rig: Rig) -> None:
    """Take off, fly a two-node path, hover with ready, land on command, take off again, go home."""
    script: list[list[BaseModel]] = [
        [
            P.Assignment(
                assignment_id=1,
                mission_id="m",
                task="T1",
                path=[pp("H1", 0, 0, 1), pp("W", 1.5, 0, 1), pp("T1", 1.5, 1.5, 1)],
                speed=0.6,
            )
        ],
        [
            P.Assignment(
                assignment_id=2,
                mission_id="m",
                kind="delivery",
                task="D1",
                path=[pp("T1", 1.5, 1.5, 1), pp("D1", 0, 1.5, 1)],
                speed=0.6,
                on_arrival="ready",
                landing_height=0.0,
            )
        ],
        [P.ReturnHome(assignment_id=3, reason="all done", path=[pp("D1", 0, 1.5, 1), pp("H1", 0, 0, 1)], speed=0.6)],
    ]

    def reply(msg: BaseModel) -> list[BaseModel]:
        if isinstance(msg, P.TaskRequest) and script:
            out = script.pop(0)
            return [m.model_copy(update={"request_id": msg.request_id}) for m in out]
        if isinstance(msg, P.Ready):
            return [
                P.Land(
                    reason="sync",
                    assignment_id=msg.assignment_id,
                    node=msg.node,
                    duration_s=1.0,
                    sync_id="s1",
                    issued_at=time.time(),
                )
            ]
        return []

    rig.server.reply = reply
    assert wait(
        lambda: "failsafe_done" in rig.kinds() or (rig.kinds().count("landed") >= 2 and rig.loop.phase == Phase.GROUND),
        60,
    )
    got = [m for m in rig.server.messages if not isinstance(m, P.Telemetry)]
    reached = [m.node for m in got if isinstance(m, P.Reached)]
    assert reached == ["W", "T1", "D1", "H1"]
    kinds = [m.type for m in got]
    assert kinds.index("ready") < kinds.index("action_done")
    assert kinds.count("task_request") >= 3
    ev = rig.kinds()
    assert ev.index("land_command") < ev.index("landed") < ev.index("action_done")
    assert rig.loop.phase == Phase.GROUND and not rig.ap.telemetry().armed
    assert np.linalg.norm(ned_to_enu(rig.peer.ned)[:2]) < 0.35  # home
    # 6 m of path, less the corners cut inside the 0.4 m pass radius at W, T1 and D1
    assert rig.loop.tasks_done == ["T1"] and rig.loop.distance_m > 4.5
    assert rig.link.stats.scans_acked > 0
    assert wait(lambda: [m for m in rig.server.messages if isinstance(m, P.Telemetry)][-1].landed, 3)
    assert any(isinstance(m, P.Telemetry) and not m.landed for m in rig.server.messages)


def test_hold_resume_and_commands_in_order(rig: Rig) -> None:
    done = {"sent": False}

    def reply(msg: BaseModel) -> list[BaseModel]:
        if isinstance(msg, P.TaskRequest) and not done["sent"]:
            done["sent"] = True
            return [
                P.Assignment(
                    assignment_id=5,
                    mission_id="m",
                    task="T",
                    request_id=msg.request_id,
                    path=[pp("H1", 0, 0, 1), pp("T", 3, 0, 1)],
                    speed=0.6,
                )
            ]
        return []

    rig.server.reply = reply
    assert wait(lambda: rig.loop.phase == Phase.FLY and rig.loop.est.position[0] > 0.5, 30)
    rig.server.push(P.Hold(reason="conflict with uav2"))
    assert wait(lambda: rig.loop.phase == Phase.HOVER, 5)
    x_hold = rig.loop.est.position[0]
    time.sleep(1.0)
    assert abs(rig.loop.est.position[0] - x_hold) < 0.5  # holding, not flying on
    rig.server.push(P.Resume(reason="clear"), P.Land(reason="operator", issued_at=time.time()))
    assert wait(lambda: rig.loop.phase == Phase.GROUND, 20)
    ev = rig.kinds()
    assert ev.index("hold") < ev.index("resume") < ev.index("land_command") < ev.index("landed")
    assert rig.loop.est.position[0] < 2.9  # the land came before it reached T


OUT_LEG = P.Assignment(
    assignment_id=1,
    mission_id="m",
    task="T",
    request_id=1,
    path=[pp("H1", 0, 0, 1), pp("A", 1.5, 0, 1), pp("T", 1.5, 3, 1)],
    speed=0.6,
)
"""The leg flown out before the ground station disappears (the link-loss tests)."""


def _fly_out_then_lose_the_server(rig: Rig) -> None:
    """Fly OUT_LEG past A, then close the ground station."""
    rig.server.reply = FirstRequest(OUT_LEG)
    assert wait(lambda: "A" in [e.get("node") for e in rig.events.events if e["event"] == "reached"], 30)
    rig.server.close()


def test_link_loss_hovers_then_returns_home() -> None:
    rig = Rig(link_loss_timeout_s=4.0)
    try:
        _fly_out_then_lose_the_server(rig)  # the ground station disappears
        assert wait(lambda: "link_lost" in rig.kinds(), 10)
        assert rig.loop.phase == Phase.HOVER, rig.events.events[-6:]
        assert wait(lambda: "failsafe_done" in rig.kinds(), 40)
        ev = rig.kinds()
        assert ev.index("link_lost") < ev.index("failsafe") < ev.index("failsafe_done")
        p = ned_to_enu(rig.peer.ned)
        assert math.hypot(p[0], p[1]) < 0.35 and p[2] < 0.1  # back home, on the ground
    finally:
        rig.close()


def test_a_silent_autopilot_stops_commanding_is_reported_and_recovered(rig: Rig) -> None:
    """Issue 21: the autopilot's heartbeat stops mid-flight -> hover on recorded setpoints only,
    ``health`` with ``autopilot_lost`` at once; heartbeats back -> offboard again, the task goes on."""

    path = [pp("H1", 0, 0, 1), pp("A", 1.0, 0, 1), pp("T", 8.0, 0, 1)]
    reply = FirstRequest(P.Assignment(assignment_id=1, mission_id="m", task="T", path=path, speed=0.6))

    def health() -> list[P.Health]:
        return [m for m in rig.server.messages if isinstance(m, P.Health)]

    rig.server.reply = reply
    assert wait(lambda: rig.loop.phase == Phase.FLY and rig.loop.est.position[0] > 0.3, 30)
    silent_at = time.monotonic()
    rig.peer.silent = True
    assert wait(lambda: any(h.autopilot_lost for h in health()), 10)
    reported_s = time.monotonic() - silent_at
    print(f"autopilot silence reported to the server after {reported_s:.2f} s")
    assert rig.loop.phase == Phase.HOVER and rig.loop.hold_reason == "autopilot lost"
    lost = next(h for h in health() if h.autopilot_lost)
    assert lost.autopilot_losses == 1
    sent = rig.peer.setpoints
    time.sleep(1.0)
    assert rig.peer.setpoints == sent, "nothing is streamed to an autopilot that went silent"
    rig.peer.silent = False
    assert wait(lambda: "autopilot_restored" in rig.kinds(), 10)
    assert wait(lambda: not health()[-1].autopilot_lost, 5)
    assert wait(lambda: "T" in [e.get("node") for e in rig.events.events if e["event"] == "reached"], 40)
    assert rig.peer.setpoints > sent
    ev = rig.kinds()
    assert ev.index("autopilot_lost") < ev.index("autopilot_restored")


def test_a_blocked_edge_is_reported_and_the_replan_flown_from_the_edge_start() -> None:
    """Issue 18: stuck on an edge (an invisible wall at x = 1) -> ``blocked`` -> the new route is flown."""
    rig = Rig(blocked_after_s=4.0)
    try:
        rig.peer.east_limit = 1.0
        first = P.Assignment(
            assignment_id=1, mission_id="m", task="T", path=[pp("H1", 0, 0, 1), pp("T", 3, 0, 1)], speed=0.6
        )
        around = P.Assignment(
            assignment_id=2,
            mission_id="m",
            task="T",
            path=[pp("H1", 0, 0, 1), pp("B", 0, 1.5, 1)],
            speed=0.6,
        )

        first_request = FirstRequest(first)

        def reply(msg: BaseModel) -> list[BaseModel]:
            if isinstance(msg, P.TaskRequest):
                return first_request(msg)
            if isinstance(msg, P.Blocked):
                rig.peer.east_limit = None
                return [around]
            return []

        rig.server.reply = reply
        assert wait(lambda: any(isinstance(m, P.Blocked) for m in rig.server.messages), 40)
        (b,) = [m for m in rig.server.messages if isinstance(m, P.Blocked)]
        assert (b.assignment_id, b.from_node, b.to_node) == (1, "H1", "T")
        assert b.stalled_s >= 4.0 and b.position[0] == pytest.approx(1.0, abs=0.15)
        assert wait(lambda: any(isinstance(m, P.Reached) and m.node == "B" for m in rig.server.messages), 40)
        reached = [(m.assignment_id, m.node) for m in rig.server.messages if isinstance(m, P.Reached)]
        assert reached[-2:] == [(2, "H1"), (2, "B")], "back to the edge's start first, then the new route"
        assert rig.loop.blocked_reports == 1 and "blocked" in rig.kinds()
    finally:
        rig.close()


def test_a_node_below_a_uav_the_floor_clearance_holds_up_is_reached_and_reported() -> None:
    """The demo's UAV hovered 0.27 m over its node for 75 s: the floor-clearance rule forbade
    descending (rightly: its altitude filter had put it 0.7 m higher than it was), and the
    node's 0.25 m z tolerance was never met. Now the node counts as reached, with an event."""
    rig = Rig(blocked_after_s=6.0, safety=SafetyLayer(SafetyConfig(min_floor_clearance=1.15)))
    try:
        task = P.Assignment(
            assignment_id=1, mission_id="m", task="T", path=[pp("H1", 0, 0, 1.2), pp("T", 1.5, 0, 0.85)], speed=0.6
        )

        rig.server.reply = FirstRequest(task)
        assert wait(lambda: any(isinstance(m, P.Reached) and m.node == "T" for m in rig.server.messages), 40)
        (ev,) = [e for e in rig.events.events if e["event"] == "descent_blocked"]
        assert ev["node"] == "T" and 0.25 < ev["dz"] <= 0.5 and ev["floor_m"] < 1.15
        assert rig.loop.blocked_reports == 0 and rig.loop.tasks_done == ["T"]
        # never down toward the 0.85 m node (5 cm of overshoot below the 1.15 m clearance was seen under load)
        assert -rig.peer.ned[2] > 1.0
    finally:
        rig.close()


def test_a_new_mission_resets_the_onboard_mission_state(rig: Rig) -> None:
    """Missions in sequence: assignment ids restart at 1; nothing of the last mission's bookkeeping is kept."""
    sent = {"n": 0}

    def reply(msg: BaseModel) -> list[BaseModel]:
        if isinstance(msg, P.TaskRequest) and sent["n"] < 2:
            sent["n"] += 1
            mid = f"m{sent['n']}"
            out_and_back = [pp("H1", 0, 0, 1), pp("T", 1.0, 0, 1)]
            path = out_and_back if sent["n"] == 1 else out_and_back[::-1]
            return [
                P.Assignment(assignment_id=1, mission_id=mid, request_id=msg.request_id, path=path, speed=0.6),
            ]
        return []

    rig.server.reply = reply

    def missions() -> list[str | None]:
        return [e.get("mission") for e in rig.events.events if e["event"] == "new_mission"]

    assert wait(lambda: missions() == ["m1", "m2"], 60), (missions(), rig.kinds()[-12:])
    assert wait(lambda: sum(isinstance(m, P.Reached) for m in rig.server.messages) >= 2, 30)
    assert rig.loop.job_mission == "m2"
    reached = [(m.assignment_id, m.node) for m in rig.server.messages if isinstance(m, P.Reached)]
    assert reached[:2] == [(1, "T"), (1, "H1")]  # the second mission's assignment 1 was flown, not ignored


def test_a_task_request_whose_answer_is_lost_is_asked_again(rig: Rig) -> None:
    """A reply lost between the server and the UAV (the suite's own race: the first request
    went out before the test set its reply) once grounded the UAV for the whole mission. The
    unanswered request is now given up after ``request_timeout_s`` with an event, and asked again."""
    answered: list[int] = []

    def reply(msg: BaseModel) -> list[BaseModel]:
        if not isinstance(msg, P.TaskRequest):
            return []
        if not any(isinstance(m, P.TaskRequest) for m in rig.server.messages[:-1]):
            return []  # the first request's answer is lost
        if answered:
            return []
        answered.append(msg.request_id)
        path = [pp("H1", 0, 0, 1), pp("T", 1.0, 0, 1)]
        return [P.Assignment(assignment_id=1, mission_id="m", request_id=msg.request_id, path=path, speed=0.6)]

    rig.server.reply = reply
    assert wait(lambda: any(isinstance(m, P.Reached) and m.node == "T" for m in rig.server.messages), 60), rig.kinds()
    (lost,) = [e for e in rig.events.events if e["event"] == "request_unanswered"][:1]
    first = next(m for m in rig.server.messages if isinstance(m, P.TaskRequest))
    assert lost["request_id"] == first.request_id and lost["waited_s"] >= rig.loop.cfg.request_timeout_s
    assert answered and answered[0] > first.request_id


def test_a_take_off_decided_in_the_first_tick_starts_from_the_floor() -> None:
    """The soak's grounded UAV: the first altitude update stalls (a numba compile on a loaded
    machine) while the welcome brings an open assignment, so the same tick takes off. The next
    update must not integrate one IMU sample over the stall (z 1 m+ "up" on the floor, a take-off
    that descends, a vehicle that never leaves the ground): until the autopilot says the vehicle
    left the floor, the take-off rests the filter on it."""
    task = P.Assignment(
        assignment_id=1, mission_id="m", task="T", path=[pp("H1", 0, 0, 1), pp("T", 1.5, 0, 1)], speed=0.6
    )
    rig = Rig(altitude=CoastingAltitude(first_update_s=1.5), welcome_assignment=task)
    try:
        assert wait(lambda: "airborne" in rig.kinds(), 30), rig.events.events[-5:]
        airborne = next(e for e in rig.events.events if e["event"] == "airborne")
        assert abs(airborne["z"] - 1.0) < 0.15
        assert wait(lambda: "arrived" in rig.kinds(), 30), rig.events.events[-5:]
        assert abs(-rig.peer.ned[2] - 1.0) < 0.2, "the vehicle really flies at 1 m"
    finally:
        rig.close()


def _flying(rig: Rig, far: float = 6.0) -> None:
    """Give the UAV a long leg and wait until it flies it in offboard."""
    leg = P.Assignment(
        assignment_id=1, mission_id="m", task="T", path=[pp("H1", 0, 0, 1), pp("T", far, 0, 1)], speed=0.3
    )
    rig.server.reply = lambda msg: (
        [leg.model_copy(update={"request_id": msg.request_id})] if isinstance(msg, P.TaskRequest) else []
    )
    assert wait(lambda: rig.loop.phase.value == "fly" and rig.peer.mode == OFFBOARD, 40), rig.kinds()


def test_an_offboard_loss_after_a_stream_gap_is_undone_and_reported() -> None:
    """A starved stream thread (no setpoint for > COM_OF_LOSS_T): the autopilot holds; the loop takes it back."""
    rig = Rig()
    try:
        _flying(rig)
        # the gap a starved companion computer leaves: nothing goes out on the MAVLink link
        with rig.ap._send_lock:
            assert wait(lambda: rig.peer.mode == HOLD, 10)
            time.sleep(0.2)
        assert wait(lambda: "offboard_restored" in rig.kinds(), 20), rig.kinds()
        (lost,) = [e for e in rig.events.events if e["event"] == "offboard_lost"]
        assert lost["failsafe"] is True and lost["stream_gap_s"] > rig.loop.cfg.offboard_gap_s
        assert rig.peer.mode == OFFBOARD and rig.loop.failsafe.offboard_losses == 1
        assert wait(lambda: any(isinstance(m, P.Health) and m.offboard_losses == 1 for m in rig.server.messages), 10)
        assert wait(lambda: rig.loop.phase.value == "fly", 10)
    finally:
        rig.close()


def test_somebody_elses_mode_change_is_held_not_fought() -> None:
    """A pilot or the ground station switches to Hold: the loop holds its job until offboard is back."""
    rig = Rig()
    try:
        _flying(rig)
        rig.peer.mode = HOLD  # not after a stream gap: someone else's command
        assert wait(lambda: "offboard_lost" in rig.kinds(), 10), rig.kinds()
        (lost,) = [e for e in rig.events.events if e["event"] == "offboard_lost"]
        assert lost["failsafe"] is False and lost["mode"] == "HOLD"
        assert wait(lambda: rig.loop.phase.value == "hover", 5)
        time.sleep(1.5 / SCALE * 3)
        assert rig.peer.mode == HOLD  # not taken back
        rig.peer.mode = OFFBOARD
        assert wait(lambda: "offboard_restored" in rig.kinds() and rig.loop.phase.value == "fly", 10), rig.kinds()
    finally:
        rig.close()


def test_a_new_assignment_waits_out_somebody_elses_mode_too() -> None:
    """The autopilot is held by another (its own GCS-link-loss failsafe, a pilot) when the server,
    back after a restart, sends a new leg: the loop keeps holding, it does not fly against the
    mode (and so reports no edge blocked); offboard back, it flies the new leg."""
    rig = Rig(blocked_after_s=2.0)
    try:
        _flying(rig)
        rig.peer.mode = HOLD
        assert wait(lambda: rig.loop.phase.value == "hover" and "offboard_lost" in rig.kinds(), 10), rig.kinds()
        rig.server.push(
            P.Assignment(
                assignment_id=2, mission_id="m", task="U", path=[pp("T", 6, 0, 1), pp("U", 6, 2, 1)], speed=0.3
            )
        )
        assert wait(lambda: rig.loop.job is not None and rig.loop.job.assignment_id == 2, 10)
        time.sleep(3.0 / SCALE * 3)
        assert rig.loop.phase.value == "hover" and rig.peer.mode == HOLD
        assert not any(isinstance(m, P.Blocked) for m in rig.server.messages)
        rig.peer.mode = OFFBOARD
        assert wait(lambda: rig.loop.phase.value == "fly" and rig.loop.job.assignment_id == 2, 10), rig.kinds()
    finally:
        rig.close()


def test_waiting_for_the_next_sensor_frame_is_not_an_overrun() -> None:
    """The wait for a frame is the loop's pacing: counted, every tick of a camera at the loop's
    rate was "over budget" and the onboard summary's median tick sat at the budget."""
    r = Rig(sensors=PacedSensors)
    try:
        assert wait(lambda: r.loop.ticks.count >= 30)
        stats = r.loop.ticks
        assert stats.over_budget <= stats.count // 2, stats.summary()
        assert stats.alarms == 0, stats.summary()
    finally:
        r.close()


def test_after_a_failsafe_return_the_link_back_hands_the_assignment_back_and_flies_the_new_plan() -> None:
    """Issue 19: the ground station came back after the link-loss failsafe flew the UAV home.

    The restored mission offers the old leg in its welcome; the agent does not resume it
    (it starts where the UAV no longer is): it sends ``abandoned`` with the node it landed
    at, then takes off for the assignment the server plans from there.
    """
    rig = Rig(link_loss_timeout_s=4.0)
    port = rig.server.port
    try:
        _fly_out_then_lose_the_server(rig)
        assert wait(lambda: "failsafe_done" in rig.kinds(), 40), rig.kinds()[-8:]

        second = P.Assignment(
            assignment_id=2, mission_id="m", task="T2", path=[pp("H1", 0, 0, 1), pp("B", 0, 1.5, 1)], speed=0.6
        )
        back = ScriptedServer(port=port)
        rig.server = back
        back.welcome_assignment = OUT_LEG.model_copy(update={"request_id": None})  # the restored mission's open leg
        back.reply = lambda msg: [second] if isinstance(msg, P.Abandoned) else []
        assert wait(lambda: any(isinstance(m, P.Abandoned) for m in back.messages), 20)
        (handed,) = [m for m in back.messages if isinstance(m, P.Abandoned)]
        assert handed.assignment_id == 1 and handed.node == "H1" and handed.landed, handed
        assert "rtl" in handed.reason
        assert wait(lambda: "B" in [e.get("node") for e in rig.events.events if e["event"] == "reached"], 40)
        flown = [e["assignment"] for e in rig.events.events if e["event"] == "assignment"]
        assert flown == [1, 2], flown  # the welcome's leg 1 was not taken up again
        recovered = [e for e in rig.events.events if e["event"] == "failsafe_recovered"]
        assert len(recovered) == 1 and recovered[0]["action"] == "rtl"
        assert rig.loop.failsafe.action is None  # armed again for the next loss
    finally:
        rig.close()
