"""The onboard loop: sensors -> altitude filter -> guidance policy -> safety layer -> MAVLink setpoint.

One :class:`OnboardLoop` flies one UAV for as many missions as the ground station gives it.
Each tick (``rate_hz``, 15 Hz by default, in vehicle time) it:

1. reads the newest sensor frame and estimates the pose: x, y and yaw from LiDAR-SLAM, z
   from the altitude filter (SLAM's z drifts, the paper's lesson), and feeds that pose back
   to the autopilot as a vision estimate;
2. handles the ground station's messages strictly in the order they came;
3. runs the current phase (on the ground, taking off, following a path, hovering, landing,
   landed for a delivery) and streams the resulting velocity setpoint;
4. sends telemetry and LiDAR sweeps for the map.

Path following: the policy steers towards the current node; nodes are reported
``reached`` one by one; at the goal the assignment's ``on_arrival`` runs (request the next
task, land for a delivery, hover and send ``ready`` for a synchronised landing, or land and
finish). ``hold`` hovers until ``resume``; ``land`` lands now (and takes off again after its
``duration_s``); ``abort`` hovers and lands.

Missions in sequence: the first assignment of a new mission (another ``mission_id``) starts
a fresh mission onboard: the altitude filter forgets the levels of the last one (keeping
the floor the UAV stands on), and the stall and blocked-edge bookkeeping (keyed on
assignment ids, which every mission numbers from 1) is cleared. While the UAV stands on
the ground the altitude filter is pinned to the floor (:meth:`AltitudeFilter.rest`):
coasting on the IMU there for the minutes between two missions drifted it by metres.

Blocked edges (:mod:`agents.blocked`): flying one edge without progress for
``blocked.after_s`` reports it (:class:`coopsar.protocol.Blocked`) and hovers for the
server's re-plan. Onboard health counters (tick overruns, scans dropped) go to the server
in a ``health`` message whenever one grows.

Link-loss failsafe (like PX4's data-link loss): when the ground link drops the UAV hovers
where it is; if the link stays down ``link_loss_timeout_s`` it flies back along the nodes it
came through and lands at home (``link_loss_action="rtl"``) or lands where it is
(``"land"``). A link that returns before the timeout resumes the interrupted phase.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Protocol, TextIO

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from agents.autopilot import Autopilot, AutopilotError, Telemetry
from agents.blocked import BlockedConfig, EdgeWatch
from agents.link import GcsLink
from agents.path import FollowConfig, PathFollower, Waypoint
from agents.safety import SafetyLayer, depth_obstacle_points, floor_footprint
from agents.sensors import SensorFrame, SensorSource, resize_depth
from coopsar import protocol as P
from coopsar.guidance_io import normalise_depth, normalise_scan, state_vector

log = logging.getLogger(__name__)


class Phase(StrEnum):
    """What the UAV is doing."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    FLY = "fly"
    HOVER = "hover"
    LANDING = "landing"
    LANDED = "landed"


class Policy(Protocol):
    def act(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]: ...


class AltitudeEstimator(Protocol):
    """The altitude filter's interface (:class:`agents.altitude.AltitudeFilter`).

    ``update`` takes the downward depth image, the IMU vertical velocity (up), the sample
    time and ``(roll, pitch)``, and returns an estimate with the world ``z`` and the
    ``floor_z`` under the vehicle (or a bare float z).
    """

    def update(
        self,
        depth_m: Any,
        imu_vz: float,
        t: float,
        attitude: tuple[float, float] | None = None,
        imu_dz: float | None = None,
    ) -> Any: ...


@dataclass(frozen=True)
class LoopConfig:
    """Onboard behaviour.

    Attributes:
        uav_id: this UAV's id.
        rate_hz: control rate in vehicle time (the paper's loop ran at 14-20 Hz).
        time_scale: vehicle seconds per wall second (a SITL run faster than real time).
        takeoff_speed: climb rate while taking off, m/s (PX4 MPC_TKO_SPEED defaults to 1.5; the
            0.3 m/s vertical limit is the guidance policy's, not the take-off's).
        land_time_s: every landing descends from hover to the surface in this time (clipped
            to ``land_speed_range``), so two UAVs told to land at the same instant touch
            down together whatever their height.
        land_speed_range: slowest and fastest descent, m/s.
        hover_gain: position-hold gain while hovering, 1/s.
        hover_speed: fastest correction while hovering, m/s.
        telemetry_hz: telemetry rate (vehicle time).
        scan_hz: rate of LiDAR sweeps sent for the map (vehicle time).
        scan_max_points: sweeps are thinned to at most this many points.
        lidar_offset: the 3-D LiDAR's position in the body frame (FLU), metres. Drivers give
            sweeps in the sensor frame; they are sent in the body frame the map expects
            (the SITL's VLP-16 sits 0.1 m above the vehicle centre).
        request_retry_s: re-ask for a task this often while none is assigned.
        link_loss_timeout_s: link down this long (vehicle time) triggers the failsafe.
        link_loss_action: ``rtl`` (back along the flown nodes, land at home) or ``land``.
        sensor_timeout_s: no sensor frame this long while flying: hover on the autopilot.
        follow: node reach tolerances.
        max_run_s: stop the loop after this long (vehicle time); ``None`` runs until stopped.
        trace_hz: rate of ``trace`` events (pose, target, action, command) while following a path; 0: off.
        approach_radius: inside this horizontal distance of the target node the loop flies
            straight at it (see :meth:`OnboardLoop._track`), metres.
        stall_s: the policy getting no ``stall_progress_m`` closer to the node for this long
            hands over to straight tracking until the node is reached, seconds.
        stall_progress_m: progress that counts, metres.
        climb_first_dz: a node more than this above is approached by tracking, climbing first, metres.
        track_speed: cruise speed while tracking, m/s.
        track_gain: tracking speed per metre of remaining stop distance, 1/s.
        lookahead: the policy and the tracker aim this far along the current graph edge
            past the UAV's projection on it (pure pursuit), metres.
        policy_goal: the goal the policy sees: the pursuit point (``carrot``, which pulls a
            UAV that drifted off the edge back onto it) or the target node itself (``node``:
            a UAV off the edge flies a new straight line that the graph never checked; the
            learned policy flew one into a low box this way). The agent gives the learned
            policy a 3 m ``lookahead``, since it was trained on goals metres away.
        footprint_radius: radius of the floor patch under the airframe the ledge rule looks at, metres.
        down_hfov_deg, down_vfov_deg: the downward camera's field of view (D455: 87 x 58 degrees).
        depth_hfov_deg, depth_vfov_deg: the forward depth camera's field of view, for the
            braking rule's obstacle points (D455: 87 x 58 degrees).
        blocked: when an edge without progress is reported blocked (:mod:`agents.blocked`).
        health_min_s: at most one ``health`` message this often, seconds (vehicle time).
        guided_takeoff_timeout_s: ArduPilot: vehicle seconds the NAV_TAKEOFF may take
            before a ``takeoff_slow`` event reports it (the loop keeps waiting).
        ledge_z_tolerance: while the ledge rule forbids descending, a node this far below
            the UAV (and within its horizontal radius) counts as reached, metres: a UAV that
            may not descend to the planned height must not stall over the node until the
            edge is reported blocked. Each such node raises a ``descent_blocked`` event.
    """

    uav_id: str
    rate_hz: float = 15.0
    time_scale: float = 1.0
    takeoff_speed: float = 0.8
    land_time_s: float = 4.0
    land_speed_range: tuple[float, float] = (0.1, 0.5)
    hover_gain: float = 1.0
    hover_speed: float = 0.3
    telemetry_hz: float = 5.0
    scan_hz: float = 2.0
    scan_max_points: int = 4000
    lidar_offset: tuple[float, float, float] = (0.0, 0.0, 0.1)
    request_retry_s: float = 1.0
    link_loss_timeout_s: float = 20.0
    link_loss_action: Literal["rtl", "land"] = "rtl"
    sensor_timeout_s: float = 1.0
    follow: FollowConfig = field(default_factory=FollowConfig)
    max_run_s: float | None = None
    trace_hz: float = 0.0
    approach_radius: float = 0.8
    stall_s: float = 4.0
    stall_progress_m: float = 0.3
    climb_first_dz: float = 0.5
    track_speed: float = 0.6
    track_gain: float = 0.8
    lookahead: float = 1.0
    policy_goal: Literal["carrot", "node"] = "carrot"
    footprint_radius: float = 0.5
    down_hfov_deg: float = 87.0
    down_vfov_deg: float = 58.0
    depth_hfov_deg: float = 87.0
    depth_vfov_deg: float = 58.0
    blocked: BlockedConfig = field(default_factory=BlockedConfig)
    health_min_s: float = 1.0
    guided_takeoff_timeout_s: float = 30.0
    ledge_z_tolerance: float = 0.5

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 100.0:
            raise ValueError(f"rate_hz must be in [1, 100], got {self.rate_hz}")
        if self.time_scale <= 0.0:
            raise ValueError(f"time_scale must be positive, got {self.time_scale}")
        if not self.ledge_z_tolerance >= 0.0:
            raise ValueError(f"ledge_z_tolerance must be >= 0, got {self.ledge_z_tolerance}")
        if not self.guided_takeoff_timeout_s > 0.0:
            raise ValueError(f"guided_takeoff_timeout_s must be positive, got {self.guided_takeoff_timeout_s}")
        if self.link_loss_action not in ("rtl", "land"):
            raise ValueError(f"link_loss_action must be 'rtl' or 'land', got {self.link_loss_action!r}")


class EventLog:
    """One JSON object per line (``{"event": ..., "uav": ..., "t": ..., "wall": ...}``) for the demo and logs."""

    def __init__(self, uav_id: str, stream: TextIO | None = None) -> None:
        self.uav_id = uav_id
        self.stream = stream if stream is not None else sys.stdout
        self.events: list[dict[str, Any]] = []
        self.context: Callable[[], dict[str, Any]] = dict
        self._lock = threading.Lock()

    def __call__(self, event: str, t: float, **fields: Any) -> None:
        rec = {
            "event": event,
            "uav": self.uav_id,
            "t": round(t, 3),
            "wall": round(time.time(), 3),
            **self.context(),
            **fields,
        }
        with self._lock:
            self.events.append(rec)
            self.stream.write(json.dumps(rec) + "\n")
            self.stream.flush()


@dataclass
class _Job:
    """The current assignment (or return path) being flown."""

    assignment_id: int
    kind: str
    task: str | None
    follower: PathFollower
    on_arrival: str
    land_duration_s: float = 0.0
    landing_height: float | None = None
    start_at: float = 0.0
    arrived: bool = False
    start_position: NDArray[np.float64] | None = None


@dataclass
class _Landing:
    """A landing in progress and what follows it."""

    surface_z: float | None
    duration_s: float | None
    then: Literal["takeoff", "stay"]
    assignment_id: int | None
    node: str | None
    speed: float = 0.3
    touchdown_t: float | None = None


@dataclass
class Estimate:
    """The loop's pose estimate (world ENU)."""

    position: NDArray[np.float64]
    yaw: float
    floor_z: float
    t: float


class OnboardLoop:
    """Flies one UAV: see the module docstring.

    Args:
        config: behaviour settings.
        autopilot: a connected :class:`Autopilot`.
        link: a started :class:`GcsLink`.
        sensors: the sensor source.
        policy: guidance policy (``act(depth, scan, state)``), e.g. ``GuidancePolicy.load()`` or ``ApfPolicy()``.
        safety: the deployment safety layer.
        altitude: the altitude filter (``update(depth_m, imu_vz, t)``).
        events: where events go (default: JSON lines on stdout).
        depth_shape: the depth resolution the policy expects (``None``: as the camera gives it).
    """

    def __init__(
        self,
        config: LoopConfig,
        autopilot: Autopilot,
        link: GcsLink,
        sensors: SensorSource,
        policy: Policy,
        safety: SafetyLayer,
        altitude: AltitudeEstimator,
        events: EventLog | None = None,
        depth_shape: tuple[int, int] | None = None,
    ) -> None:
        self.cfg = config
        self.ap = autopilot
        self.link = link
        self.sensors = sensors
        self.policy = policy
        self.safety = safety
        self.altitude = altitude
        self.events = events or EventLog(config.uav_id)
        self.events.context = lambda: {
            "odo": round(self.distance_m, 3),
            "airtime": round(self.flight_time_s, 3),
            "policy_share": round(self.policy_ticks / max(1, self.policy_ticks + self.track_ticks), 3),
        }
        self.depth_shape = depth_shape
        self.phase = Phase.GROUND
        self.job: _Job | None = None
        self.job_mission: str | None = None
        self.resume_phase = Phase.FLY
        self.landing: _Landing | None = None
        self.node: str | None = None
        self.hold_reason: str | None = None
        self.prev_action = np.zeros(3)
        self.est: Estimate | None = None
        self.frame: SensorFrame | None = None
        self.frame_wall = 0.0
        self.home: NDArray[np.float64] | None = None
        self.odom_yaw0 = 0.0
        self.breadcrumb: list[Waypoint] = []
        self.hover_at: NDArray[np.float64] | None = None
        self.cruise_z: float | None = None
        self.request_id = 0
        self.outstanding_request: int | None = None
        self.next_request_t = 0.0
        self.link_down_since: float | None = None
        self.failsafe: str | None = None
        self.mission_done = False
        self.after_takeoff: Callable[[], None] | None = None
        self.takeoff_z = 0.0
        self._guided_takeoff: float | None = None  # vehicle time of the NAV_TAKEOFF, while it climbs
        self._guided_takeoff_due = False  # ArduPilot on the ground: NAV_TAKEOFF still to send
        self._ledge_hold = False  # the last command had its descent removed by the ledge rule
        self.next_telemetry_t = 0.0
        self.next_scan_t = 0.0
        self.distance_m = 0.0
        self._last_xy: NDArray[np.float64] | None = None
        self.flight_time_s = 0.0
        self.tasks_done: list[str] = []
        self.collisions = 0
        self._crashed = False
        self._ever_connected = False
        self._next_trace = 0.0
        self._resting_since: float | None = None
        self._progress_key: tuple[int, int] | None = None
        self._best_dist = math.inf
        self._best_t = 0.0
        self._stalled_key: tuple[int, int] | None = None
        self.policy_ticks = 0
        self.track_ticks = 0
        self._stop = threading.Event()
        self._t0: float | None = None
        self.ticks = TickStats(budget_s=1.0 / config.rate_hz)
        self._command_wait_s = 0.0  # this tick's deliberate waits on autopilot commands
        self._altitude_warm = False
        self.edges = EdgeWatch(config.blocked)
        self.blocked_reports = 0
        self._health_sent: tuple[int, int, int, bool] = (0, 0, 0, False)
        self._next_health_t = 0.0
        self.autopilot_lost = False
        self.autopilot_losses = 0

    # ------------------------------------------------------------------ running
    def stop(self) -> None:
        self._stop.set()

    @property
    def now(self) -> float:
        """Vehicle time: the last sensor stamp, advanced by wall time since it arrived."""
        if self.frame is None:
            return 0.0
        return self.frame.t + (time.monotonic() - self.frame_wall) * self.cfg.time_scale

    def run(self) -> None:
        """Tick at ``rate_hz`` until :meth:`stop` (or ``max_run_s``)."""
        period = 1.0 / (self.cfg.rate_hz * self.cfg.time_scale)
        next_tick = time.monotonic()
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                self.step(timeout_s=period)
            except Exception as exc:  # a bug in one tick must not drop the airframe out of the sky
                log.exception("onboard loop tick failed")
                self.events("loop_error", self.now, error=f"{type(exc).__name__}: {exc}", phase=self.phase.value)
                if self.phase not in (Phase.GROUND, Phase.LANDED):
                    with contextlib.suppress(Exception):
                        self.ap.set_velocity((0.0, 0.0, 0.0), 0.0)
            waited, self._command_wait_s = self._command_wait_s, 0.0
            if self.ticks.record(time.monotonic() - started, waited) and self.est is not None:
                self.events("overrun", self.now, tick_ms=round(self.ticks.last_s * 1e3, 1), phase=self.phase.value)
            if self.cfg.max_run_s is not None and self._t0 is not None and self.now - self._t0 > self.cfg.max_run_s:
                break
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_tick = time.monotonic()

    def step(self, timeout_s: float = 0.05) -> None:
        """One control tick."""
        frame = self.sensors.read(timeout_s)
        if frame is not None:
            self.frame, self.frame_wall = frame, time.monotonic()
            self._estimate(frame)
            if self._t0 is None:
                self._t0 = frame.t
                self.events("start", frame.t, position=self.est.position.round(3).tolist())
        if self.est is None:
            return
        tel = self.ap.telemetry()
        self._watch_vehicle(tel)
        self._watch_autopilot(tel)
        for msg in self.link.poll():
            self._handle(msg)
        self._watch_link()
        stale = (time.monotonic() - self.frame_wall) * self.cfg.time_scale > self.cfg.sensor_timeout_s
        if stale and self.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER, Phase.LANDING):
            self._command_zero()
        else:
            self._run_phase(tel)
        self._report(tel)

    # ------------------------------------------------------------------ estimation
    def _estimate(self, f: SensorFrame) -> None:
        x, y, _slam_z, yaw = f.slam_pose
        rest = getattr(self.altitude, "rest", None)
        # Standing on the floor: pinned there, not coasting on the IMU (also in a take-off
        # until the vehicle lifts off: the NAV_TAKEOFF climb is measured from it). Not before the first
        # update: that call compiles the filter's numba kernel (seconds on a loaded machine,
        # holding the GIL), which must happen at start-up, not in the first tick of a take-off,
        # where it starved the setpoint stream into the autopilot's offboard-loss failsafe.
        # Take-off counts as standing until the land detector says the vehicle left the
        # floor: when the take-off is decided in the same tick as that first update (an
        # assignment waiting in the welcome), the next update would otherwise integrate one
        # IMU sample over the whole compile (26 vehicle s at x2: +1.9 m on the floor), the
        # take-off would then descend, and the autopilot auto-disarm the vehicle where it stood.
        if (
            rest is not None
            and self._altitude_warm
            and self.phase in (Phase.GROUND, Phase.LANDED, Phase.TAKEOFF)
            and self.ap.telemetry().landed
        ):
            alt = rest(f.t)
        else:
            alt = self.altitude.update(f.down_depth, f.imu_vz, f.t, attitude=(f.roll, f.pitch), imu_dz=f.imu_dz)
            self._altitude_warm = True
        z = _as_float(alt)
        if hasattr(alt, "floor_z"):
            floor_z = float(alt.floor_z)
        elif math.isfinite(f.floor_range):
            floor_z = z - f.floor_range * math.cos(f.roll) * math.cos(f.pitch)
        else:
            floor_z = self.est.floor_z if self.est is not None else z
        pos = np.array([x, y, z])
        if self.home is None:
            self.home = pos.copy()
            self.odom_yaw0 = float(yaw)
        if self._last_xy is not None and self.phase not in (Phase.GROUND, Phase.LANDED):
            self.distance_m += float(np.linalg.norm(pos[:2] - self._last_xy))
            if self.est is not None:
                self.flight_time_s += max(0.0, f.t - self.est.t)
        self._last_xy = pos[:2].copy()
        self.est = Estimate(position=pos, yaw=float(yaw), floor_z=float(floor_z), t=f.t)
        self.ap.send_vision_pose(pos, float(yaw), f.roll, f.pitch)

    def _watch_vehicle(self, tel: Telemetry) -> None:
        if tel.crashed and not self._crashed:
            self.collisions += 1
            self.events("collision", self.now, position=self.est.position.round(3).tolist(), phase=self.phase.value)
        self._crashed = tel.crashed

    # ------------------------------------------------------------------ ground messages
    def _handle(self, msg: BaseModel) -> None:
        t = self.now
        if isinstance(msg, P.Welcome):
            self.events("connected", t, mission=msg.mission_id, state=msg.mission_state)
            if self.failsafe is None and self.hold_reason == "link lost":
                self._resume_after_hold()
            self.outstanding_request = None
            self.next_request_t = t
            if msg.node and self.node is None:
                self.node = msg.node
            if msg.assignment is not None and (
                self.job is None or self.job.assignment_id != msg.assignment.assignment_id
            ):
                self._accept_assignment(msg.assignment, resume=True)
        elif isinstance(msg, P.Assignment):
            self.outstanding_request = None
            if self.job is not None and self.job.assignment_id == msg.assignment_id:
                return  # the server repeating the assignment already being flown
            self._accept_assignment(msg)
        elif isinstance(msg, P.ReturnHome):
            self.outstanding_request = None
            if self.job is not None and self.job.assignment_id == msg.assignment_id:
                return
            ret = P.Assignment(
                assignment_id=msg.assignment_id,
                mission_id=self.job_mission or "",
                kind="return",
                path=msg.path,
                speed=msg.speed,
                on_arrival="finish",
            )
            self._accept_assignment(ret)
        elif isinstance(msg, P.Idle):
            self.outstanding_request = None
            self.next_request_t = t + msg.retry_after_s
            if self.phase in (Phase.FLY, Phase.TAKEOFF) and self.job is None:
                self._hover("idle")
        elif isinstance(msg, P.Hold):
            self.events("hold", t, reason=msg.reason, node=msg.node)
            if self.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER):
                self._hover(msg.reason)
            elif self.phase == Phase.GROUND and self.job is not None:
                self.job.start_at = math.inf
                self.hold_reason = msg.reason
        elif isinstance(msg, P.Resume):
            self.events("resume", t, reason=msg.reason)
            if self.phase == Phase.GROUND and self.job is not None:
                self.job.start_at = t
                self.hold_reason = None
            else:
                self._resume_after_hold()
        elif isinstance(msg, P.Land):
            self.events("land_command", t, reason=msg.reason, sync_id=msg.sync_id, issued_at=msg.issued_at)
            self._start_landing(
                surface_z=msg.landing_height,
                duration_s=msg.duration_s,
                assignment_id=msg.assignment_id if msg.assignment_id is not None else self._job_id(),
                node=msg.node or self.node,
            )
        elif isinstance(msg, P.Abort):
            self.events("abort", t, reason=msg.reason)
            self.job = None
            if msg.land and self.phase not in (Phase.GROUND, Phase.LANDED):
                self._start_landing(None, None, None, self.node)
            elif self.phase in (Phase.FLY, Phase.TAKEOFF):
                self._hover("abort")
        elif isinstance(msg, P.MissionComplete):
            self.mission_done = True
            self.outstanding_request = None
            self.events("mission_complete", t, mission=msg.mission_id, reason=msg.reason)
            self.next_request_t = t + 2.0
            if self.job is None and self.phase in (Phase.HOVER, Phase.FLY, Phase.TAKEOFF):
                self._start_landing(None, None, None, self.node, finish=True)
        elif isinstance(msg, P.Error):
            self.outstanding_request = None
            if msg.code == "no_mission":
                self.next_request_t = t + 2.0
            else:
                self.events("server_error", t, code=msg.code, message=msg.message)
                self.next_request_t = t + self.cfg.request_retry_s

    def _job_id(self) -> int | None:
        return self.job.assignment_id if self.job is not None else None

    def _accept_assignment(self, a: P.Assignment, resume: bool = False) -> None:
        t = self.now
        if a.mission_id and a.mission_id != self.job_mission:
            self._new_mission(a.mission_id)
        points = [Waypoint(p.node, p.position) for p in a.path]
        start_index = 1
        if resume and self.est is not None and len(points) > 1:
            d = [np.linalg.norm(np.array(p.position[:2]) - self.est.position[:2]) for p in points]
            start_index = max(1, int(np.argmin(d)))
        elif self.est is not None and len(points) > 1 and self.phase not in (Phase.GROUND, Phase.LANDED):
            # Away from path[0] (a re-plan after a blocked edge: the UAV is part-way along
            # it): fly back to path[0] first, along the edge it came by, not a new straight
            # line to path[1] that the graph never checked.
            off = float(np.linalg.norm(np.array(points[0].position[:2]) - self.est.position[:2]))
            if off > 2.5 * self.cfg.follow.pass_radius:
                start_index = 0
        follower = PathFollower(
            points, self.cfg.follow, start_index=start_index, fly_through=a.kind == "task" and a.on_arrival == "none"
        )
        self.job_mission = a.mission_id
        self.mission_done = False
        self.job = _Job(
            assignment_id=a.assignment_id,
            kind=a.kind,
            task=a.task,
            follower=follower,
            on_arrival=a.on_arrival,
            land_duration_s=a.land_duration_s,
            landing_height=a.landing_height,
            start_at=t + a.start_delay_s,
            start_position=None if self.est is None else self.est.position.copy(),
        )
        self.events(
            "assignment",
            t,
            assignment=a.assignment_id,
            kind=a.kind,
            task=a.task,
            path=[p.node for p in a.path],
            on_arrival=a.on_arrival,
            start_delay_s=a.start_delay_s,
        )
        if self.cruise_z is None or a.path:
            self.cruise_z = float(a.path[min(start_index, len(a.path) - 1)].position[2])
        self.hold_reason = None
        if self.phase in (Phase.FLY, Phase.HOVER):
            self.phase = Phase.FLY if a.start_delay_s <= 0 else Phase.HOVER
            if self.phase == Phase.HOVER:
                self.hold_reason = "start delay"
                self._set_hover_point()

    def _new_mission(self, mission_id: str) -> None:
        """The first assignment of another mission: forget what belonged to the last one."""
        previous = self.job_mission
        self.job_mission = mission_id
        self.edges.reset()
        self._progress_key, self._stalled_key, self._best_dist = None, None, math.inf
        self.mission_done = False
        reset = getattr(self.altitude, "reset", None)
        if previous is not None and reset is not None and self.est is not None:
            # Keep the floor under the UAV (and its z); forget the last mission's levels.
            reset(self.est.floor_z, float(self.est.position[2]))
        self.events("new_mission", self.now, mission=mission_id, previous=previous, node=self.node)

    # ------------------------------------------------------------------ phases
    def _run_phase(self, tel: Telemetry) -> None:
        t = self.now
        if self.phase == Phase.GROUND:
            self._ground(tel, t)
        elif self.phase == Phase.TAKEOFF:
            self._takeoff(t)
        elif self.phase == Phase.FLY:
            self._fly(t)
        elif self.phase == Phase.HOVER:
            self._hover_tick(t)
        elif self.phase == Phase.LANDING:
            self._landing_tick(tel, t)
        elif self.phase == Phase.LANDED:
            self._landed_tick(t)

    def _ground(self, tel: Telemetry, t: float) -> None:
        if self.job is not None:
            if t >= self.job.start_at:
                z = float(self.job.follower.points[0].position[2])
                self._take_off(z, then=self._begin_job)
            return
        self._maybe_request(t)

    def _maybe_request(self, t: float) -> None:
        if not self.link.connected or self.outstanding_request is not None or t < self.next_request_t:
            return
        self.request_id += 1
        self.outstanding_request = self.request_id
        self.link.send(P.TaskRequest(request_id=self.request_id, node=self.node))
        self.next_request_t = t + self.cfg.request_retry_s
        self._request_sent_t = t

    def _take_off(self, z: float, then: Callable[[], None]) -> None:
        """Arm, enter offboard and climb to world altitude ``z``; then call ``then``."""
        began = time.monotonic()
        try:
            if not self.ap.telemetry().armed:
                self.ap.arm()
            if self._ardupilot:
                self.ap.start_offboard(takeoff=False)  # the take-off is flown across ticks (_guided_climb)
            else:
                self.ap.start_offboard()
        except AutopilotError as exc:
            self._command_wait_s += time.monotonic() - began
            self.events("takeoff_failed", self.now, error=str(exc))
            if self.job is not None:
                self.job.start_at = self.now + 2.0
            return
        self._command_wait_s += time.monotonic() - began
        self.takeoff_z = z
        self.after_takeoff = then
        self._guided_takeoff_due = self._ardupilot and self.ap.telemetry().landed
        self._guided_takeoff = None
        self.phase = Phase.TAKEOFF
        self.hover_at = self.est.position.copy()
        self.hover_at[2] = z
        if not self.breadcrumb:
            self.breadcrumb = [Waypoint(None, (float(self.est.position[0]), float(self.est.position[1]), z))]
        self.events("takeoff", self.now, target_z=round(z, 3))

    def _takeoff(self, t: float) -> None:
        if self._guided_climb(t):
            return
        p = self.est.position
        dz = self.takeoff_z - p[2]
        if abs(dz) < 0.1:
            self.phase = Phase.HOVER
            self.hold_reason = None
            self._set_hover_point()
            then, self.after_takeoff = self.after_takeoff, None
            self.events("airborne", t, z=round(float(p[2]), 3))
            if then is not None:
                then()
            return
        vz = float(np.clip(1.5 * dz, -self.cfg.takeoff_speed, self.cfg.takeoff_speed))
        self._command_world(self._hold_xy(self.hover_at), vz, 0.0)

    @property
    def _ardupilot(self) -> bool:
        """Whether the autopilot is ArduPilot (vehicles without a ``firmware`` are PX4-like)."""
        return getattr(self.ap, "firmware", "px4") == "ardupilot"

    def _guided_climb(self, t: float) -> bool:
        """ArduPilot: take off with NAV_TAKEOFF, across ticks; True while it is not done.

        ArduCopter ignores velocity setpoints on the ground and flies its GUIDED take-off
        to the end before it takes them again (the SITL profile does the same), so the
        NAV_TAKEOFF asks for the whole climb to ``takeoff_z`` (relative to the take-off
        point, both in the altitude filter's frame, which the vision pose feeds the
        vehicle). It is sent from a tick that has just fed that pose, and the loop keeps
        ticking while the vehicle climbs (filter updated, vision pose fed), so take-off
        target and completion are in the same frame: the frame the cruise height is in.
        """
        if self._guided_takeoff_due:
            self._guided_takeoff_due = False
            alt = max(self.takeoff_z - float(self.est.position[2]), 0.1)
            try:
                self.ap.takeoff(alt)
            except AutopilotError as exc:
                self.events("takeoff_failed", self.now, error=str(exc))
                return False  # velocity from here: ArduCopter ignores it until it flies
            self._guided_takeoff = t
            self.events("guided_takeoff", t, altitude=round(alt, 3))
        if self._guided_takeoff is None:
            return False
        tel = self.ap.telemetry()
        if tel.landed_state == "in_air" and t - self._guided_takeoff > 0.5:
            self._guided_takeoff = None
            return False
        if t - self._guided_takeoff > self.cfg.guided_takeoff_timeout_s:
            self.events("takeoff_slow", t, after_s=round(t - self._guided_takeoff, 1), state=tel.landed_state)
            self._guided_takeoff = t  # report again after another timeout
        self._command_world(self._hold_xy(self.hover_at), 0.0, 0.0)  # ignored until the take-off ends
        return True

    def _begin_job(self) -> None:
        if self.job is None:
            self._maybe_request(self.now)
            return
        if self.now < self.job.start_at:
            self.hold_reason = "start delay"
            return
        self.phase = Phase.FLY

    def _fly(self, t: float) -> None:
        job = self.job
        if job is None:
            self._hover("no task")
            return
        if t < job.start_at:
            self._hover("start delay")
            return
        pos = self.est.position
        held = job.follower.target_position()[2] if self._ledge_hold else None
        for wp in job.follower.update(pos, self.cfg.ledge_z_tolerance if self._ledge_hold else None):
            if held is not None and pos[2] - float(held) > job.follower.config.z_tolerance:
                # The floor seen below says why: a ledge under the footprint, or a floor nearer
                # than the clearance (then the filter's z is what disagrees with the plan).
                fp = self._footprint()
                floor = round(float(np.min(fp)), 3) if fp is not None and fp.size else None
                dz = round(float(pos[2] - held), 3)
                self.events("descent_blocked", self.now, node=wp.node, z=round(float(pos[2]), 3), dz=dz, floor_m=floor)
            self._reached(job, wp)
            held = None
        if job.follower.done:
            self._arrive(job)
            return
        target = job.follower.target_position()
        key = (job.assignment_id, job.follower.index)
        dist = float(np.linalg.norm(target[:2] - pos[:2]))
        if self._progress_key != key or dist < self._best_dist - self.cfg.stall_progress_m:
            self._progress_key, self._best_dist, self._best_t = key, dist, t
        if t - self._best_t > self.cfg.stall_s:
            self._stalled_key = key
        if self._watch_edge(job, pos, target, t):
            return
        stalled = self._stalled_key == key
        aim = job.follower.carrot(pos, self.cfg.lookahead, start=job.start_position)
        if dist < self.cfg.approach_radius or stalled or target[2] - pos[2] > self.cfg.climb_first_dz:
            self._track(aim, job.follower.stop_distance(pos), "stalled" if stalled else "approach")
        else:
            self._steer(aim if self.cfg.policy_goal == "carrot" else target, job.follower.stop_distance(pos))

    def _watch_edge(self, job: _Job, pos: NDArray[np.float64], target: NDArray[np.float64], t: float) -> bool:
        """Report the current edge blocked after ``blocked.after_s`` without progress; True when it was."""
        f = job.follower
        i = f.index
        if job.assignment_id < 0 or not 0 < i < len(f.points):
            return False
        key = (self.job_mission or "", job.assignment_id, i)
        hit = self.edges.update(key, f.points[i - 1].node, f.points[i].node, pos, target, t)
        if hit is None:
            return False
        self.blocked_reports += 1
        position = (float(pos[0]), float(pos[1]), float(pos[2]))
        self.link.send(
            P.Blocked(
                assignment_id=job.assignment_id,
                from_node=hit.from_node,
                to_node=hit.to_node,
                position=position,
                stalled_s=hit.stalled_s,
            )
        )
        self.events("blocked", t, assignment=job.assignment_id, a=hit.from_node, b=hit.to_node, stalled_s=hit.stalled_s)
        # Hover and wait for the re-plan the server pushes; ask for it if none comes.
        self.job = None
        self._hover("awaiting task")
        self.next_request_t = t + 2.0
        return True

    def _track(self, target: NDArray[np.float64], stop_distance: float, why: str) -> None:
        """Fly straight at ``target`` (a graph node: free space, edges clear by construction).

        Used for the last metre to a node, for big climbs (climbing first: the policy,
        limited to 0.3 m/s vertically, would fly into the step), and when the policy has made no progress for
        ``stall_s`` (the APF-style repulsion can balance the attraction to a goal near a
        wall). The safety layer's brake, emergency back-off and ledge rule still apply.
        """
        e, f = self.est, self.frame
        d = target - e.position
        horiz = float(np.linalg.norm(d[:2]))
        speed = min(self.cfg.track_speed, self.cfg.track_gain * max(stop_distance, horiz))
        v_xy = d[:2] / horiz * speed if horiz > 1e-6 else np.zeros(2)
        vz = float(np.clip(self.cfg.hover_gain * d[2], -self.safety.config.vz_max, self.safety.config.vz_max))
        if d[2] > self.cfg.climb_first_dz:
            v_xy = v_xy * 0.25  # climb first, then go; descents go first (the ledge rule holds z)
        heading = math.atan2(d[1], d[0]) if horiz > 0.3 else e.yaw
        err = math.atan2(math.sin(heading - e.yaw), math.cos(heading - e.yaw))
        yaw_rate = float(np.clip(1.5 * err, -self.safety.config.yaw_rate_max, self.safety.config.yaw_rate_max))
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        body = np.array([c * v_xy[0] + s * v_xy[1], -s * v_xy[0] + c * v_xy[1], vz])
        # The same brake and emergency back-off as the policy's commands: the closing parts
        # go, the line along the edge stays (a doorway is flown through, not backed out of).
        body, avoided = self.safety.avoid(body, f.scan, self._obstacle_points())
        fwd, left, vz = (float(v) for v in body)  # the limiter keeps |v_z| <= vz_max
        if "emergency" in avoided:
            yaw_rate = 0.0
        overrides = list(avoided)
        self._ledge_hold = vz < 0.0 and (floor := self._footprint()) is not None and self.safety.descent_blocked(floor)
        if self._ledge_hold:
            vz = 0.0
            overrides.append("ledge")
        self.track_ticks += 1
        self._command_body(fwd, left, vz, yaw_rate)
        self._maybe_trace(target, None, (fwd, left, vz, yaw_rate), [f"track:{why}", *overrides])

    def _maybe_trace(
        self,
        target: NDArray[np.float64],
        action: NDArray[np.float64] | None,
        cmd: tuple[float, float, float, float],
        overrides: list[str],
    ) -> None:
        if self.cfg.trace_hz <= 0 or self.now < self._next_trace:
            return
        self._next_trace = self.now + 1.0 / self.cfg.trace_hz
        e, f = self.est, self.frame
        self.events(
            "trace",
            self.now,
            pos=[round(float(v), 3) for v in e.position],
            slam_z=round(float(f.slam_pose[2]), 3),
            yaw=round(e.yaw, 3),
            target=[round(float(v), 3) for v in target],
            action=None if action is None else [round(float(v), 3) for v in action],
            cmd=[round(float(v), 3) for v in cmd],
            overrides=overrides,
            scan_min=round(float(np.min(f.scan)), 3),
            # Cumulative link counters: the demo differences them per mission.
            scans_sent=self.link.stats.scans_sent,
            scans_acked=self.link.stats.scans_acked,
        )

    def _steer(self, target: NDArray[np.float64], stop_distance: float) -> None:
        f, e = self.frame, self.est
        depth = f.depth if self.depth_shape is None else resize_depth(f.depth, self.depth_shape)
        depth_n = normalise_depth(depth)[None]
        scan_n = normalise_scan(f.scan)
        state = state_vector(e.position, e.yaw, target, e.floor_z, self.prev_action)
        action = np.asarray(self.policy.act(depth_n, scan_n, state), dtype=np.float64)
        self.prev_action = np.clip(action, -1.0, 1.0)
        cmd = self.safety.apply(action, f.scan, stop_distance, self._footprint(), self._obstacle_points())
        self._ledge_hold = "ledge" in cmd.overrides
        self._command_body(cmd.v_forward, cmd.v_left, cmd.v_z, cmd.yaw_rate)
        self.policy_ticks += 1
        self._maybe_trace(target, action, (cmd.v_forward, cmd.v_left, cmd.v_z, cmd.yaw_rate), list(cmd.overrides))

    def _obstacle_points(self) -> NDArray[np.float64] | None:
        """Forward depth-camera surface points (body frame) for the safety layer's braking rule."""
        d = self.frame.depth
        brake_range = self.safety.config.brake_range
        if d is None or np.ndim(d) != 2 or brake_range <= 0.0:
            return None
        return depth_obstacle_points(d, self.cfg.depth_hfov_deg, self.cfg.depth_vfov_deg, max_range=brake_range)

    def _footprint(self) -> NDArray[np.float64] | None:
        """Floor ranges under the airframe only (:func:`agents.safety.floor_footprint`), for the ledge rule."""
        d = self.frame.down_depth
        if d is None or d.ndim != 2:
            return None
        f = self.frame
        return floor_footprint(
            d, self.cfg.footprint_radius, self.cfg.down_hfov_deg, self.cfg.down_vfov_deg, (f.roll, f.pitch)
        )

    def _reached(self, job: _Job, wp: Waypoint) -> None:
        if wp.node is not None:
            self.node = wp.node
        if wp.node is not None and job.assignment_id >= 0:
            self.link.send(P.Reached(assignment_id=job.assignment_id, node=wp.node))
        self.breadcrumb.append(wp)
        self.events("reached", self.now, assignment=job.assignment_id, node=wp.node)

    def _arrive(self, job: _Job) -> None:
        t = self.now
        goal = job.follower.goal
        self.events("arrived", t, assignment=job.assignment_id, node=goal.node, task=job.task, kind=job.kind)
        if job.task is not None and job.kind == "task":
            self.tasks_done.append(job.task)
        self.cruise_z = float(goal.position[2])
        if job.on_arrival == "none":
            self.job = None
            self._hover("awaiting task")
            self.next_request_t = t
            self._maybe_request(t)
        elif job.on_arrival == "land":
            job.arrived = True
            self._start_landing(job.landing_height, job.land_duration_s, job.assignment_id, goal.node)
        elif job.on_arrival == "ready":
            job.arrived = True
            self._hover("ready")
            self.link.send(P.Ready(assignment_id=job.assignment_id, node=goal.node or ""))
            self.events("ready", t, assignment=job.assignment_id, node=goal.node)
        else:  # finish
            self.job = None
            self._start_landing(None, None, job.assignment_id, goal.node, finish=True)

    def _hover(self, reason: str) -> None:
        self._ledge_hold = False  # set again by the next flown command
        if self.phase != Phase.HOVER:
            self.resume_phase = self.phase if self.phase in (Phase.FLY, Phase.TAKEOFF) else Phase.FLY
            self.phase = Phase.HOVER
            self._set_hover_point()
        self.hold_reason = reason

    def _set_hover_point(self) -> None:
        self.hover_at = self.est.position.copy()
        if self.cruise_z is not None and abs(self.cruise_z - self.hover_at[2]) < 0.5:
            self.hover_at[2] = self.cruise_z

    def _resume_after_hold(self) -> None:
        if self.phase != Phase.HOVER:
            return
        self.hold_reason = None
        if self.job is not None and not self.job.arrived:
            self.phase = Phase.FLY
        elif self.job is None:
            self.next_request_t = self.now
            self._maybe_request(self.now)

    def _hover_tick(self, t: float) -> None:
        if self.hold_reason == "start delay" and self.job is not None and t >= self.job.start_at:
            self.hold_reason = None
            self.phase = Phase.FLY
            return
        if self.hold_reason == "awaiting task" or (self.job is None and self.hold_reason in (None, "idle")):
            self._maybe_request(t)
        if self.hold_reason is None and self.job is not None and not self.job.arrived:
            self.phase = Phase.FLY
            return
        p = self.est.position
        vz = float(np.clip(self.cfg.hover_gain * (self.hover_at[2] - p[2]), -0.3, 0.3))
        self._command_world(self._hold_xy(self.hover_at), vz, 0.0)

    def _hold_xy(self, at: NDArray[np.float64]) -> NDArray[np.float64]:
        d = (at[:2] - self.est.position[:2]) * self.cfg.hover_gain
        n = float(np.linalg.norm(d))
        if n > self.cfg.hover_speed:
            d *= self.cfg.hover_speed / n
        return d

    def _start_landing(
        self,
        surface_z: float | None,
        duration_s: float | None,
        assignment_id: int | None,
        node: str | None,
        finish: bool = False,
    ) -> None:
        if self.phase in (Phase.GROUND, Phase.LANDED):
            return
        p = self.est.position
        # The descent profile uses the floor the downward camera sees (the server's
        # landing_height is only a hint); touchdown is the autopilot's land detector.
        height = max(0.0, float(p[2] - self.est.floor_z))
        lo, hi = self.cfg.land_speed_range
        speed = float(np.clip(height / self.cfg.land_time_s, lo, hi))
        self.landing = _Landing(
            surface_z=surface_z,
            duration_s=None if finish else duration_s,
            then="stay" if finish or duration_s is None else "takeoff",
            assignment_id=assignment_id,
            node=node,
            speed=speed,
        )
        self.phase = Phase.LANDING
        self.hover_at = p.copy()
        self.events("landing", self.now, node=node, height=round(height, 3), speed=round(speed, 3))

    def _landing_tick(self, tel: Telemetry, t: float) -> None:
        lg = self.landing
        height = float(self.est.position[2] - self.est.floor_z)
        resting = height < 0.03 and abs(float(tel.velocity[2])) < 0.03
        if resting and self._resting_since is None:
            self._resting_since = t
        elif not resting:
            self._resting_since = None
        if tel.landed or (self._resting_since is not None and t - self._resting_since > 1.0):
            self._resting_since = None
            self._touchdown(t)
            return
        self._command_world(self._hold_xy(self.hover_at), -lg.speed, 0.0)

    def _touchdown(self, t: float) -> None:
        lg = self.landing
        lg.touchdown_t = t
        self.ap.stream(False)
        try:
            self.ap.disarm()
        except AutopilotError as exc:
            self.events("disarm_failed", t, error=str(exc))
        self.events("landed", t, node=lg.node, assignment=lg.assignment_id)
        self.phase = Phase.LANDED
        if lg.then == "stay":
            self.phase = Phase.GROUND
            self.landing = None
            self.breadcrumb = []
            if self.failsafe is not None:
                self.events("failsafe_done", t, action=self.failsafe)
            self.next_request_t = t + self.cfg.request_retry_s

    def _landed_tick(self, t: float) -> None:
        lg = self.landing
        if lg is None:
            self.phase = Phase.GROUND
            return
        if lg.duration_s is not None and t - lg.touchdown_t >= lg.duration_s:
            z = self.cruise_z if self.cruise_z is not None else self.est.position[2] + 1.0

            def done() -> None:
                if lg.assignment_id is not None and lg.node is not None:
                    self.link.send(P.ActionDone(assignment_id=lg.assignment_id, node=lg.node))
                    self.events("action_done", self.now, assignment=lg.assignment_id, node=lg.node)
                if self.job is not None and self.job.assignment_id == lg.assignment_id:
                    self.job = None
                self.landing = None
                self._hover("awaiting task")
                # The server normally pushes the return leg on action_done; ask only if it does not.
                self.next_request_t = self.now + 2.0

            self._take_off(z, then=done)

    # ------------------------------------------------------------------ link loss
    def _watch_link(self) -> None:
        t = self.now
        if self.link.connected:
            self._ever_connected = True
            if self.link_down_since is not None:
                self.events("link_restored", t, down_s=round(t - self.link_down_since, 3))
            self.link_down_since = None
            return
        if not self._ever_connected:
            return
        if self.link_down_since is None:
            self.link_down_since = t
            self.events("link_lost", t, phase=self.phase.value)
            if self.phase in (Phase.FLY, Phase.TAKEOFF):
                self._hover("link lost")
        elif (
            self.failsafe is None
            and t - self.link_down_since > self.cfg.link_loss_timeout_s
            and self.phase in (Phase.FLY, Phase.HOVER, Phase.TAKEOFF)
        ):
            self._failsafe(self.cfg.link_loss_action)

    # ------------------------------------------------------------------ autopilot loss
    def _watch_autopilot(self, tel: Telemetry) -> None:
        """The autopilot's heartbeat stopped (``Autopilot.link_lost``) or came back.

        Recovery: while it is lost the client sends the autopilot nothing (its own
        offboard-loss failsafe holds, then lands, as PX4 and ArduPilot do), the loop hovers on
        recorded setpoints only, and the server is told at once (``health`` with
        ``autopilot_lost``, an operator alert). When heartbeats return the loop re-enters
        offboard if the vehicle is still airborne and resumes what it was doing; a vehicle
        that landed meanwhile is left to :meth:`_watch_vehicle`'s landing logic.
        """
        lost = bool(getattr(self.ap, "link_lost", False))
        if lost == self.autopilot_lost:
            return
        self.autopilot_lost = lost
        t = self.now
        if lost:
            self.autopilot_losses += 1
            self.events("autopilot_lost", t, phase=self.phase.value)
            if self.phase in (Phase.FLY, Phase.TAKEOFF):
                self._hover("autopilot lost")
        else:
            self.events("autopilot_restored", t, phase=self.phase.value, landed=bool(tel.landed))
            if not tel.landed and self.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER):
                began = time.monotonic()
                try:
                    self.ap.start_offboard()
                except AutopilotError as exc:
                    self.events("autopilot_error", t, error=str(exc))
                    return
                finally:
                    self._command_wait_s += time.monotonic() - began
                if self.hold_reason == "autopilot lost":
                    self._resume_after_hold()
        self._maybe_health(t, force=True)

    def _failsafe(self, action: str) -> None:
        self.failsafe = action
        self.events("failsafe", self.now, action=action)
        self.job = None
        if action == "land" or len(self.breadcrumb) < 1:
            self._start_landing(None, None, None, self.node, finish=True)
            return
        back = list(reversed(self.breadcrumb))
        here = Waypoint(None, tuple(float(v) for v in self.est.position))
        follower = PathFollower([here, *back], self.cfg.follow, start_index=1)
        self.job = _Job(-1, "return", None, follower, "finish", start_at=self.now)
        self.phase = Phase.FLY
        self.hold_reason = None

    # ------------------------------------------------------------------ commands and reports
    def _command_body(self, forward: float, left: float, up: float, yaw_rate: float) -> None:
        c, s = math.cos(self.est.yaw), math.sin(self.est.yaw)
        self.ap.set_velocity((c * forward - s * left, s * forward + c * left, up), yaw_rate)

    def _command_world(self, vxy: NDArray[np.float64], vz: float, yaw_rate: float) -> None:
        self.ap.set_velocity((float(vxy[0]), float(vxy[1]), vz), yaw_rate)

    def _command_zero(self) -> None:
        if self.phase != Phase.GROUND:
            self.ap.set_velocity((0.0, 0.0, 0.0), 0.0)

    def _report(self, tel: Telemetry) -> None:
        t = self.now
        e = self.est
        if t >= self.next_telemetry_t:
            self.next_telemetry_t = t + 1.0 / self.cfg.telemetry_hz
            battery = min(1.0, max(0.0, tel.battery_remaining / 100.0)) if tel.battery_remaining >= 0 else 1.0
            v = tel.velocity if np.all(np.isfinite(tel.velocity)) else np.zeros(3)
            self.link.send_telemetry(
                P.Telemetry(
                    t=float(t),
                    position=tuple(float(x) for x in e.position),
                    velocity=tuple(float(x) for x in v),
                    yaw=e.yaw,
                    battery=battery,
                    mode=tel.mode[:32],
                    armed=tel.armed,
                    landed=self.phase in (Phase.GROUND, Phase.LANDED),
                    node=self.node,
                )
            )
        self._maybe_health(t)
        f = self.frame
        if f.cloud is not None and len(f.cloud) and t >= self.next_scan_t and self.phase != Phase.GROUND:
            self.next_scan_t = t + 1.0 / self.cfg.scan_hz
            pts = f.cloud
            if len(pts) > self.cfg.scan_max_points:
                step = math.ceil(len(pts) / self.cfg.scan_max_points)
                pts = pts[::step]
            pts = np.asarray(pts, dtype=np.float32) + np.asarray(self.cfg.lidar_offset, dtype=np.float32)
            self.link.send_scan(pts, self.odometry_pose(), f.t)

    def _maybe_health(self, t: float, force: bool = False) -> None:
        """Send the health counters when one grew (at most every ``health_min_s``, unless ``force``)."""
        counts = (
            self.ticks.alarms,
            int(getattr(self.link.stats, "scans_dropped", 0)),
            self.autopilot_losses,
            self.autopilot_lost,
        )
        if counts == self._health_sent or (t < self._next_health_t and not force):
            return
        self._health_sent, self._next_health_t = counts, t + self.cfg.health_min_s
        self.link.send(
            P.Health(
                t=float(t),
                tick_overruns=counts[0],
                tick_max_ms=round(self.ticks.max_s * 1e3, 1),
                scans_dropped=counts[1],
                autopilot_losses=counts[2],
                autopilot_lost=counts[3],
            )
        )

    def odometry_pose(self) -> tuple[float, float, float, float]:
        """The pose in the odometry frame the map expects: origin and heading at the take-off pose."""
        d = self.est.position - self.home
        c, s = math.cos(-self.odom_yaw0), math.sin(-self.odom_yaw0)
        yaw = math.atan2(math.sin(self.est.yaw - self.odom_yaw0), math.cos(self.est.yaw - self.odom_yaw0))
        return (float(c * d[0] - s * d[1]), float(s * d[0] + c * d[1]), float(d[2]), yaw)

    def summary(self) -> dict[str, Any]:
        """Per-UAV figures for the mission report."""
        return {
            "uav": self.cfg.uav_id,
            "distance_m": round(self.distance_m, 2),
            "flight_time_s": round(self.flight_time_s, 2),
            "tasks": list(self.tasks_done),
            "collisions": self.collisions,
            "scans_sent": self.link.stats.scans_sent,
            "scans_acked": self.link.stats.scans_acked,
            "scans_dropped": self.link.stats.scans_dropped,
            "scans_refused": self.link.stats.scans_refused,
            "scans_pending": self.link.pending_scans,  # sent or buffered, no ack (yet) at this moment
            "policy_share": round(self.policy_ticks / max(1, self.policy_ticks + self.track_ticks), 3),
            "ticks": self.ticks.summary(),
            "blocked_reports": self.blocked_reports,
            "stale_setpoints": int(getattr(self.ap, "stale_setpoints", 0)),
        }


@dataclass
class TickStats:
    """Control-tick durations: a tick longer than its budget leaves the last setpoint flying blind.

    ``record`` returns True for a tick over ``alarm`` budgets (reported as an ``overrun``
    event, at most once a second), so a starved CPU shows up in the onboard log instead of
    as an unexplained crash. The time a tick deliberately waited on autopilot commands (arm,
    the 1.2 s setpoint lead before offboard) is not an overrun: the vehicle is on the ground
    or streaming the loop's own setpoint meanwhile, and counting it made every take-off an
    operator alert.
    """

    budget_s: float
    alarm: float = 3.0
    count: int = 0
    over_budget: int = 0
    alarms: int = 0
    max_s: float = 0.0
    last_s: float = 0.0
    _recent: list[float] = field(default_factory=list)
    _last_alarm: float = -math.inf

    def record(self, seconds: float, command_wait_s: float = 0.0) -> bool:
        """Count one tick of ``seconds``, of which ``command_wait_s`` were waits on autopilot commands."""
        seconds = max(0.0, seconds - command_wait_s)
        self.count += 1
        self.last_s = seconds
        self.max_s = max(self.max_s, seconds)
        self.over_budget += seconds > self.budget_s
        self._recent.append(seconds)
        if len(self._recent) > 4096:
            del self._recent[:2048]
        now = time.monotonic()
        if seconds > self.alarm * self.budget_s and now - self._last_alarm >= 1.0:
            self._last_alarm = now
            self.alarms += 1
            return True
        return False

    def summary(self) -> dict[str, float]:
        recent = np.asarray(self._recent) if self._recent else np.zeros(1)
        return {
            "count": self.count,
            "over_budget": self.over_budget,
            "p50_ms": round(float(np.percentile(recent, 50)) * 1e3, 2),
            "p99_ms": round(float(np.percentile(recent, 99)) * 1e3, 2),
            "max_ms": round(self.max_s * 1e3, 2),
        }


def _as_float(z: Any) -> float:
    """The altitude filter may return a float or an estimate object with ``z``/``altitude``."""
    if isinstance(z, int | float | np.floating):
        return float(z)
    for name in ("z", "altitude", "height"):
        if hasattr(z, name):
            return float(getattr(z, name))
    raise TypeError(f"altitude filter returned {type(z).__name__}, expected a float or an object with .z")
