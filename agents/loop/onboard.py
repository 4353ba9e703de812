"""The onboard loop's dispatcher: one control tick, the phase it runs, the reports it sends.

:class:`OnboardLoop` holds what the phases share (pose estimate, sensor frame, job, landing,
autopilot, ground link, event log) and, each tick, estimates the pose, watches the vehicle
and both links (:class:`agents.loop.failsafe.Failsafe`), hands the ground station's messages
to :class:`agents.loop.messages.GroundMessages`, runs the current phase
(:mod:`agents.loop.phases`) and sends telemetry, health and LiDAR sweeps
(:class:`agents.loop.reports.Reports`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.autopilot import Autopilot, Telemetry
from agents.blocked import EdgeWatch
from agents.link import GcsLink
from agents.loop.config import LoopConfig
from agents.loop.events import EventLog
from agents.loop.failsafe import Failsafe
from agents.loop.messages import GroundMessages
from agents.loop.phases import PhaseSet
from agents.loop.reports import Reports
from agents.loop.state import AltitudeEstimator, Estimate, Job, Landing, Phase, Policy
from agents.loop.ticks import TickStats
from agents.path import Waypoint
from agents.safety import SafetyLayer
from agents.sensors import SensorFrame, SensorSource

log = logging.getLogger(__name__)


class OnboardLoop:
    """Flies one UAV: see :mod:`agents.loop`.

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
            "policy_share": self.phases.fly.policy_share,
        }
        self.depth_shape = depth_shape
        self.phase = Phase.GROUND
        self.job: Job | None = None
        self.job_mission: str | None = None
        self.resume_phase = Phase.FLY
        self.landing: Landing | None = None
        self.node: str | None = None
        self.hold_reason: str | None = None
        self.est: Estimate | None = None
        self.frame: SensorFrame | None = None
        self.frame_wall = 0.0
        self.lag_s = 0.0  # how late commands may come (see _track_lag), seconds
        self.home: NDArray[np.float64] | None = None
        self.odom_yaw0 = 0.0
        self.breadcrumb: list[Waypoint] = []
        self.hover_at: NDArray[np.float64] | None = None
        self.cruise_z: float | None = None
        self.next_request_t = 0.0
        self.mission_done = False
        self.ledge_hold = False  # the last command had its descent removed by the ledge rule
        self.distance_m = 0.0
        self._last_xy: NDArray[np.float64] | None = None
        self.flight_time_s = 0.0
        self.tasks_done: list[str] = []
        self.collisions = 0
        self._crashed = False
        self._stop = threading.Event()
        self._t0: float | None = None
        self.ticks = TickStats(budget_s=1.0 / (config.rate_hz * config.time_scale))  # wall seconds
        self.command_wait_s = 0.0  # this tick's time off budget (:meth:`off_budget`)
        self._altitude_warm = False
        self.edges = EdgeWatch(config.blocked)
        self.blocked_reports = 0
        self.phases = PhaseSet.build(self)
        self.failsafe = Failsafe(self)
        self.messages = GroundMessages(self)
        self.reports = Reports(self)

    # ------------------------------------------------------------------ running
    @contextlib.contextmanager
    def off_budget(self) -> Iterator[None]:
        """Time what a tick does on purpose outside its compute budget, so that it is not an overrun.

        Waits on autopilot commands (arm, disarm, the offboard lead), the wait for the next
        sensor frame (the loop's pacing), and the altitude filter's one-off compile at start-up
        (:class:`agents.loop.ticks.TickStats` subtracts them).
        """
        began = time.monotonic()
        try:
            yield
        finally:
            self.command_wait_s += time.monotonic() - began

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
            waited, self.command_wait_s = self.command_wait_s, 0.0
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
        with self.off_budget():
            frame = self.sensors.read(timeout_s)
        if frame is not None:
            self._track_lag(frame.t)
            self.frame, self.frame_wall = frame, time.monotonic()
            self._estimate(frame)
            if self._t0 is None:
                self._t0 = frame.t
                self.events("start", frame.t, position=self.est.position.round(3).tolist())
        if self.est is None:
            return
        tel = self.ap.telemetry()
        self._watch_vehicle(tel)
        self.failsafe.watch_autopilot(tel)
        self.failsafe.watch_mode(tel)
        for msg in self.link.poll():
            self.messages.handle(msg)
        self.failsafe.watch_link()
        stale = (time.monotonic() - self.frame_wall) * self.cfg.time_scale > self.cfg.sensor_timeout_s
        if stale and self.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER, Phase.LANDING):
            self._command_zero()
        else:
            self.phases[self.phase].tick(tel, self.now)
        self.reports.send(tel)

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
            with self.off_budget() if not self._altitude_warm else contextlib.nullcontext():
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

    def _track_lag(self, t: float) -> None:
        """How late commands may come: the lateness of this frame, or the last one's decaying.

        The frame interval (vehicle time) beyond the expected one (a control period or a
        sensor frame period, the longer) is the time the last command flew unrevised; the
        safety layer brakes for it (capped at ``max_lag_s``).
        """
        prev = self.frame.t if self.frame is not None else None
        if prev is None or not t > prev:
            return
        late = max(0.0, t - prev - max(1.0 / self.cfg.rate_hz, self.cfg.frame_period_s))
        self.lag_s = min(self.cfg.max_lag_s, max(late, self.lag_s - self.cfg.lag_decay * (t - prev)))
        set_lag = getattr(self.safety, "set_lag", None)
        if set_lag is not None:
            set_lag(self.lag_s)

    def _watch_vehicle(self, tel: Telemetry) -> None:
        if tel.crashed and not self._crashed:
            self.collisions += 1
            self.events("collision", self.now, position=self.est.position.round(3).tolist(), phase=self.phase.value)
        self._crashed = tel.crashed

    # ------------------------------------------------------------------ commands and reports
    def command_body(self, forward: float, left: float, up: float, yaw_rate: float) -> None:
        c, s = math.cos(self.est.yaw), math.sin(self.est.yaw)
        self.ap.set_velocity((c * forward - s * left, s * forward + c * left, up), yaw_rate)

    def command_world(self, vxy: NDArray[np.float64], vz: float, yaw_rate: float) -> None:
        self.ap.set_velocity((float(vxy[0]), float(vxy[1]), vz), yaw_rate)

    def hold_xy(self, at: NDArray[np.float64]) -> NDArray[np.float64]:
        """Horizontal velocity back to ``at`` (proportional, capped at ``hover_speed``)."""
        d = (at[:2] - self.est.position[:2]) * self.cfg.hover_gain
        n = float(np.linalg.norm(d))
        if n > self.cfg.hover_speed:
            d *= self.cfg.hover_speed / n
        return d

    def _command_zero(self) -> None:
        if self.phase != Phase.GROUND:
            self.ap.set_velocity((0.0, 0.0, 0.0), 0.0)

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
            "policy_share": self.phases.fly.policy_share,
            "ticks": self.ticks.summary(),
            "blocked_reports": self.blocked_reports,
            "stale_setpoints": int(getattr(self.ap, "stale_setpoints", 0)),
        }


def _as_float(z: Any) -> float:
    """The altitude filter may return a float or an estimate object with ``z``/``altitude``."""
    if isinstance(z, int | float | np.floating):
        return float(z)
    for name in ("z", "altitude", "height"):
        if hasattr(z, name):
            return float(getattr(z, name))
    raise TypeError(f"altitude filter returned {type(z).__name__}, expected a float or an object with .z")
