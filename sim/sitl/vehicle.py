"""One simulated UAV behaving toward MAVLink clients like PX4 in offboard mode.

The process steps :class:`sim.dynamics.Quadrotor` in real time (or ``speed`` times faster),
runs the :class:`sim.sitl.autopilot.Autopilot` state machine on the vehicle's *estimated*
pose, speaks MAVLink 2 over UDP (:mod:`sim.sitl.link`) and publishes its sensors on the
binary channel (:mod:`sim.channel`).

Estimator: like PX4's EKF2 fed by the companion's LiDAR SLAM, the pose the autopilot flies
on and reports in LOCAL_POSITION_NED is the SLAM odometry (:mod:`sim.sensors.odometry`:
x, y, yaw within a centimetre / a tenth of a degree, z drifting), propagated between SLAM
updates with the true motion. When the companion sends VISION_POSITION_ESTIMATE or
ODOMETRY, the newest such pose replaces the SLAM pose for as long as it stays fresher than
``vision_timeout_s``. Ground truth never reaches MAVLink; it is published on the sensor
channel with the truth flag, for evaluation only.

Telemetry (rates in vehicle time, changeable with MAV_CMD_SET_MESSAGE_INTERVAL; the
defaults are PX4's for an onboard/vision link, ``configure_streams_to_default`` in PX4's
``src/modules/mavlink/mavlink_main.cpp``): HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, BATTERY_STATUS
1 Hz, EXTENDED_SYS_STATE 2 Hz, LOCAL_POSITION_NED 30 Hz, ATTITUDE 30 Hz, ALTITUDE 10 Hz,
DISTANCE_SENSOR 10 Hz (a downward rangefinder), GLOBAL_POSITION_INT 5 Hz, VFR_HUD 4 Hz,
HOME_POSITION 0.5 Hz, GPS_GLOBAL_ORIGIN 0.1 Hz, plus COMMAND_ACK, STATUSTEXT, PARAM_VALUE
(:mod:`sim.sitl.params`), AUTOPILOT_VERSION, TIMESYNC and the mission protocol's replies
(:mod:`sim.sitl.mission`, all three mission types). Each stream keeps its own phase (the
next due time advances by exactly one period), so a 30 Hz stream averages 30 Hz on a 50 Hz
physics tick; a rate above the tick rate is capped at one message per tick.

Geodetic output: GLOBAL_POSITION_INT, HOME_POSITION and GPS_GLOBAL_ORIGIN map the local
frame to WGS-84 about the scenario's ``origin`` (default :class:`coopsar.scenario.GeoOrigin`)
with :mod:`coopsar.geo`; SET_GPS_GLOBAL_ORIGIN moves it, as it sets PX4's EKF origin.
Altitudes are the estimate's, so they carry the SLAM z drift the onboard altitude filter
corrects (a landed vehicle can read decimetres to metres off the floor: 0.74 m after
the MAVSDK conformance test's short flight).

Commands (every COMMAND_LONG / COMMAND_INT parameter may be NaN: MAVSDK sends NaN in the
parameters a command does not use, per the MAVLink command protocol, so none is used
unguarded): MAV_CMD_COMPONENT_ARM_DISARM (param2 = 21196 forces), MAV_CMD_NAV_TAKEOFF
(param7: height above the take-off point in metres, since indoors there is no AMSL
datum; NaN or <= 0: MIS_TAKEOFF_ALT), MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH,
MAV_CMD_DO_SET_MODE and SET_MODE (PX4 custom modes: OFFBOARD, POSCTL, AUTO.LOITER = hold,
AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL), MAV_CMD_NAV_LOITER_UNLIM (hold),
MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE, MAV_CMD_GET_HOME_POSITION,
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES; anything else is acknowledged UNSUPPORTED.
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED / LOCAL_OFFSET_NED / BODY_NED /
BODY_OFFSET_NED with velocity (or position) and yaw rate (or yaw).

``firmware="ardupilot"`` (``--firmware ardupilot``) is an ArduCopter-like profile: HEARTBEAT
as MAV_AUTOPILOT_ARDUPILOTMEGA with ArduCopter custom modes (GUIDED 4, LOITER 5, RTL 6,
LAND 9, BRAKE 17; DO_SET_MODE param2 / SET_MODE carry the number), GUIDED semantics in the
autopilot (take-off only by NAV_TAKEOFF in GUIDED, no stream needed to enter, velocity
ignored on the ground, GUID_TIMEOUT stop), ArduPilot parameter names with C-cast encoding.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsar.frames import (
    enu_to_ned,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
    yaw_rate_enu_to_ned,
    yaw_rate_ned_to_enu,
)
from coopsar.geo import Geodetic, enu_to_geodetic
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from sim.channel import SensorPublisher
from sim.dynamics import Quadrotor, QuadrotorParams, floor_heights
from sim.envs.batched import resolve_scenario
from sim.scene import SimScene
from sim.sitl.autopilot import Autopilot, AutopilotParams, CommandResult, Setpoint, SetpointKind
from sim.sitl.link import MAV, MavlinkLink
from sim.sitl.mission import MissionServer
from sim.sitl.modes import ARDU_LOITER, ARDU_TO_MODE, Mode, ardu_custom_mode, mode_from_px4
from sim.sitl.params import ParamTable
from sim.sitl.rtl import ReturnPlanner
from sim.sitl.suite import SensorSuite, SuiteParams

F64 = NDArray[np.float64]

FORCE_MAGIC = 21196
_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111 << 3
_IGNORE_YAW = 1 << 10
_IGNORE_YAW_RATE = 1 << 11

#: Default telemetry rates, Hz, by message name.
DEFAULT_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 30.0,
    "ALTITUDE": 10.0,
    "DISTANCE_SENSOR": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "VFR_HUD": 4.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 0.1,
}
_MSG_IDS = {
    "HEARTBEAT": MAV.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": MAV.MAVLINK_MSG_ID_SYS_STATUS,
    "BATTERY_STATUS": MAV.MAVLINK_MSG_ID_BATTERY_STATUS,
    "EXTENDED_SYS_STATE": MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "LOCAL_POSITION_NED": MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ATTITUDE": MAV.MAVLINK_MSG_ID_ATTITUDE,
    "DISTANCE_SENSOR": MAV.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    "HOME_POSITION": MAV.MAVLINK_MSG_ID_HOME_POSITION,
    "ALTITUDE": MAV.MAVLINK_MSG_ID_ALTITUDE,
    "GLOBAL_POSITION_INT": MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "VFR_HUD": MAV.MAVLINK_MSG_ID_VFR_HUD,
    "GPS_GLOBAL_ORIGIN": MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
}
_NAMES = {v: k for k, v in _MSG_IDS.items()}
#: Sent on request only (MAV_CMD_REQUEST_MESSAGE), never streamed.
_ON_REQUEST = {MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}


@dataclass(frozen=True)
class BatteryParams:
    """A 6S 10 Ah LiPo on a ~4 kg quadrotor.

    Attributes:
        capacity_mah: capacity, mAh.
        cells: series cells.
        hover_current_a: current in flight, A (~400 W hover for 4 kg at ~100 W/kg).
        idle_current_a: armed-on-ground / electronics current, A.
    """

    capacity_mah: float = 10000.0
    cells: int = 6
    hover_current_a: float = 18.0
    idle_current_a: float = 0.8


@dataclass(frozen=True)
class VehicleConfig:
    """One SITL vehicle process.

    Attributes:
        scenario: shipped scenario name, path, or a :class:`Scenario`.
        uav: the UAV id in the scenario (its home pose is the spawn, landed).
        mavlink: MAVLink address (``udpin:127.0.0.1:0`` listens on an OS-chosen port).
        sensors: sensor channel ``host:port`` to serve on, or ``None`` for no channel.
        speed: time acceleration (1 = real time).
        sysid: MAVLink system id (default: the UAV's 1-based index in the scenario).
        seed: noise seed.
        physics_hz: dynamics and autopilot rate.
        sensor_hz: depth / scan / downward / SLAM rate.
        cloud_hz: 3-D LiDAR sweep rate (0: no cloud).
        imu_hz: IMU sample rate.
        vision_timeout_s: companion vision poses older than this are ignored.
        autopilot: autopilot behaviour (``guided`` is forced on for ``firmware="ardupilot"``).
        suite: sensor models.
        battery: battery model.
        firmware: ``"px4"`` or ``"ardupilot"`` (the ArduCopter-like profile).
        mavlink_key: 32-byte MAVLink 2 signing key; None: unsigned (standard clients).
        mavlink_allow_unsigned: with a key, still accept unsigned frames (never bad signatures).
    """

    scenario: str | Scenario = "sapience"
    uav: str = "uav1"
    mavlink: str = "udpin:127.0.0.1:0"
    sensors: str | None = "127.0.0.1:0"
    speed: float = 1.0
    sysid: int | None = None
    seed: int = 0
    physics_hz: float = 50.0
    sensor_hz: float = 10.0
    cloud_hz: float = 5.0
    imu_hz: float = 50.0
    vision_timeout_s: float = 0.5
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
    suite: SuiteParams = field(default_factory=SuiteParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    firmware: str = "px4"
    mavlink_key: bytes | None = field(default=None, repr=False)
    mavlink_allow_unsigned: bool = False

    def __post_init__(self) -> None:
        if self.firmware not in ("px4", "ardupilot"):
            raise ValueError(f"firmware must be 'px4' or 'ardupilot', got {self.firmware!r}")
        if not self.speed > 0.0:
            raise ValueError(f"speed must be > 0, got {self.speed}")
        for name in ("physics_hz", "sensor_hz", "imu_hz"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.cloud_hz < 0.0:
            raise ValueError("cloud_hz must be >= 0")
        if self.sysid is not None and not 1 <= self.sysid <= 254:
            raise ValueError(f"sysid must be in 1..254, got {self.sysid}")


class SitlVehicle:
    """The vehicle: build it, read :meth:`ready_info`, then :meth:`run` until stopped.

    Raises:
        KeyError: naming an unknown UAV id.
    """

    def __init__(self, config: VehicleConfig) -> None:
        self.config = cfg = config
        self.scenario = resolve_scenario(cfg.scenario)
        ids = [u.id for u in self.scenario.uavs]
        if cfg.uav not in ids:
            raise KeyError(f"unknown UAV {cfg.uav!r}; the scenario has {', '.join(ids)}")
        self.uav = self.scenario.uav(cfg.uav)
        self.sysid = cfg.sysid or ids.index(cfg.uav) + 1
        self.scene = SimScene.from_scenario(self.scenario)
        self.quad = Quadrotor(1, self.scene, QuadrotorParams(radius=self.uav.radius))
        home = np.array(self.uav.home.position, dtype=np.float64)
        home[2] = max(home[2], floor_heights(home[None], self.scene)[0])  # under a mezzanine: the ground
        self.quad.reset([0], home[None, :], [self.uav.home.yaw], landed=True)
        self.home = self.quad.pos[0].copy()
        self.planner = ReturnPlanner(WaypointGraph(self.scenario), self.uav.id, self.home, self.uav.radius)
        self.ardupilot = cfg.firmware == "ardupilot"
        ap_params = replace(cfg.autopilot, guided=True) if self.ardupilot else cfg.autopilot
        self.autopilot = Autopilot(ap_params, planner=self.planner.plan)
        self._ardu_hold = ARDU_LOITER
        self.suite = SensorSuite(self.scene, cfg.suite, cfg.seed)
        self.link = MavlinkLink(cfg.mavlink, self.sysid, key=cfg.mavlink_key, allow_unsigned=cfg.mavlink_allow_unsigned)
        o = self.scenario.geo_origin
        self.origin = Geodetic(o.lat, o.lon, o.alt)
        self.missions = MissionServer(self.link.mav)
        self.params = ParamTable(
            self.autopilot, self.link.mav, self.sysid, cfg.battery.cells, cfg.battery.capacity_mah, cfg.firmware
        )
        self.publisher: SensorPublisher | None = None
        if cfg.sensors is not None:
            host, _, port = cfg.sensors.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"sensor address must be host:port, got {cfg.sensors!r}")
            self.publisher = SensorPublisher(host, int(port))
        self.t = 0.0
        self._rates = {k: v for k, v in DEFAULT_RATES.items()}
        self._next = dict.fromkeys(self._rates, 0.0)
        self._vision: tuple[F64, float, float] | None = None
        self._est_err = np.zeros(3)
        self._yaw_err = 0.0
        self._tick = 0
        self._next_sensor = 0.0
        self._next_cloud = 0.0
        self._next_imu = 0.0
        self._imu = (0.0, np.zeros(3))
        self._used_mah = 0.0
        self.rejected = 0
        self.suite.step_slam(self.quad, 1.0 / cfg.sensor_hz)
        self._slam_to_estimate()

    # ---------------------------------------------------------------- public
    def ready_info(self) -> dict[str, Any]:
        """What the orchestrator needs: bound ports and ids (printed as one JSON line)."""
        return {
            "event": "ready",
            "uav": self.uav.id,
            "sysid": self.sysid,
            "scenario": self.scenario.name,
            "mavlink": {
                "mode": self.link.address.mode,
                "host": self.link.host,
                "port": self.link.port,
                "signed": self.link.signed,
            },
            "sensors": None if self.publisher is None else {"host": self.publisher.host, "port": self.publisher.port},
            "speed": self.config.speed,
            "firmware": self.config.firmware,
        }

    @property
    def est_pos(self) -> F64:
        """The autopilot's position estimate (world ENU)."""
        return self.quad.pos[0] + self._est_err

    @property
    def est_yaw(self) -> float:
        return _wrap(float(self.quad.yaw[0]) + self._yaw_err)

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Run in (accelerated) real time until ``stop`` is set or ``duration_s`` of vehicle time pass."""
        stop = stop or threading.Event()
        dt = 1.0 / self.config.physics_hz
        speed = self.config.speed
        wall0 = time.monotonic() - self.t / speed
        while not stop.is_set():
            if duration_s is not None and self.t >= duration_s:
                break
            due = wall0 + (self.t + dt) / speed
            while True:
                remaining = due - time.monotonic()
                for m in self.link.poll(min(max(remaining, 0.0), 0.05)):
                    try:
                        self.handle(m)
                    except (ValueError, TypeError, OverflowError, AttributeError, KeyError) as exc:
                        self.rejected += 1
                        text = f"Rejected {m.get_type()}: {exc}"
                        self.link.mav.statustext_send(MAV.MAV_SEVERITY_WARNING, text.encode()[:50])
                if remaining <= 0.0 or stop.is_set():
                    break
            if time.monotonic() - due > 0.25:
                wall0 = time.monotonic() - (self.t + dt) / speed
            self.step(dt)

    def step(self, dt: float) -> None:
        """Advance vehicle time by ``dt``: autopilot, physics, sensors, telemetry."""
        q, ap = self.quad, self.autopilot
        cmd = ap.update(self.t, self.est_pos, self.est_yaw, float(q.yaw[0]), bool(q.landed[0]))
        q.step(np.array([cmd]), dt)
        self.t += dt
        if q.collided[0] and not ap.crashed:
            ap.crash()
        self._battery(dt)
        self._estimate()
        self._sensors()
        self._telemetry()
        self.missions.tick()
        for text in [*ap.drain_messages(), *self.params.warnings]:
            sev = MAV.MAV_SEVERITY_EMERGENCY if "Crash" in text else MAV.MAV_SEVERITY_INFO
            if "Failsafe" in text or "denied" in text:
                sev = MAV.MAV_SEVERITY_WARNING
            self.link.mav.statustext_send(sev, text.encode()[:50])
        self.params.warnings.clear()

    def close(self) -> None:
        self.link.close()
        if self.publisher is not None:
            self.publisher.close()

    # ---------------------------------------------------------------- estimator
    def _slam_to_estimate(self) -> None:
        s = self.suite.slam
        assert s is not None
        self._est_err = s.pos - s.true_pos
        self._yaw_err = _wrap(s.yaw - s.true_yaw)

    def _estimate(self) -> None:
        if self._vision is not None:
            _pos, _yaw, t_rx = self._vision
            if self.t - t_rx <= self.config.vision_timeout_s:
                return
            self._vision = None
        if self.suite.slam is not None:
            self._slam_to_estimate()

    # ---------------------------------------------------------------- sensors
    def _sensors(self) -> None:
        cfg, q, s = self.config, self.quad, self.suite
        if self.t + 1e-9 >= self._next_imu:
            self._next_imu += 1.0 / cfg.imu_hz
            vz, att = s.step_imu(q, 1.0 / cfg.imu_hz)
            self._imu = (vz, att)
            if self.publisher is not None:
                self.publisher.publish(
                    "imu", self._tick, self.t, {"vz": np.array([vz]), "attitude": att, "t": np.array([self.t])}
                )
        if self.t + 1e-9 < self._next_sensor:
            return
        self._next_sensor += 1.0 / cfg.sensor_hz
        slam = s.step_slam(q, 1.0 / cfg.sensor_hz)
        if self._vision is None:
            self._slam_to_estimate()
        pub = self.publisher
        if pub is None:
            self._tick += 1
            return
        seq, t = self._tick, self.t
        pub.publish("slam", seq, t, {"pose": np.array([*slam.pos, slam.yaw])})
        pub.publish("depth", seq, t, {"depth": s.forward_depth(q)})
        pub.publish("scan", seq, t, {"ranges": s.planar_scan(q)})
        pub.publish("down", seq, t, {"depth": s.down_depth(q)})
        if cfg.cloud_hz > 0 and t + 1e-9 >= self._next_cloud:
            self._next_cloud += 1.0 / cfg.cloud_hz
            pub.publish("cloud", seq, t, {"points": s.cloud(q)})
        roll, pitch = q.attitude()
        pub.publish(
            "truth",
            seq,
            t,
            {
                "pos": q.pos[0].copy(),
                "vel": q.vel[0].copy(),
                "attitude": np.array([roll[0], pitch[0], q.yaw[0]]),
                "yaw_rate": q.yaw_rate[:1].copy(),
                "est_pos": self.est_pos.copy(),
                "flags": np.array(
                    [q.landed[0], q.collided[0], self.autopilot.armed, self.autopilot.failsafe], dtype=np.uint8
                ),
            },
            truth=True,
        )
        pub.end_tick(seq, t)
        self._tick += 1

    # ---------------------------------------------------------------- telemetry
    def _telemetry(self) -> None:
        """Send each stream that is due. The due time advances by one period (phase kept),
        so the average rate is the set rate even when it does not divide the tick rate; a
        stream more than a period behind (a rate above the tick rate, or a new rate)
        restarts its phase from now."""
        for name, rate in self._rates.items():
            if rate <= 0.0 or self.t + 1e-9 < self._next[name]:
                continue
            period = 1.0 / rate
            self._next[name] += period
            if self._next[name] <= self.t:
                self._next[name] = self.t + period
            self.send(name)

    def send(self, name: str) -> bool:
        """Send one telemetry message by name now; False if this vehicle does not produce it."""
        mav, q, ap = self.link.mav, self.quad, self.autopilot
        ms = int(self.t * 1000) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
            if ap.mode in (Mode.OFFBOARD, Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL):
                base |= MAV.MAV_MODE_FLAG_GUIDED_ENABLED | MAV.MAV_MODE_FLAG_AUTO_ENABLED
            if ap.armed:
                base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
            if ap.crashed:
                state = MAV.MAV_STATE_EMERGENCY
            elif ap.failsafe:
                state = MAV.MAV_STATE_CRITICAL
            else:
                state = MAV.MAV_STATE_ACTIVE if ap.armed else MAV.MAV_STATE_STANDBY
            if self.ardupilot:
                custom, autopilot = ardu_custom_mode(ap.mode, self._ardu_hold), MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
            else:
                custom, autopilot = ap.mode.custom_mode, MAV.MAV_AUTOPILOT_PX4
            mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, autopilot, base, custom, state)
        elif name == "LOCAL_POSITION_NED":
            p = enu_to_ned(self.est_pos)
            v = enu_to_ned(q.vel[0])
            mav.local_position_ned_send(ms, *map(float, p), *map(float, v))
        elif name == "ATTITUDE":
            att = self._imu[1]  # the flight controller's estimate: truth plus the IMU model's error
            mav.attitude_send(
                ms,
                float(att[0]),
                float(att[1]),
                yaw_enu_to_ned(self.est_yaw),
                0.0,
                0.0,
                yaw_rate_enu_to_ned(float(q.yaw_rate[0])),
            )
        elif name == "EXTENDED_SYS_STATE":
            hint = ap.landed_state_hint
            if q.landed[0]:
                ls = MAV.MAV_LANDED_STATE_ON_GROUND
            elif hint == "takeoff":
                ls = MAV.MAV_LANDED_STATE_TAKEOFF
            elif hint == "landing":
                ls = MAV.MAV_LANDED_STATE_LANDING
            else:
                ls = MAV.MAV_LANDED_STATE_IN_AIR
            mav.extended_sys_state_send(MAV.MAV_VTOL_STATE_UNDEFINED, ls)
        elif name == "SYS_STATUS":
            bits = (
                MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                | MAV.MAV_SYS_STATUS_SENSOR_LASER_POSITION
                | MAV.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | MAV.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | MAV.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | MAV.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | MAV.MAV_SYS_STATUS_SENSOR_BATTERY
                | MAV.MAV_SYS_STATUS_PREARM_CHECK
            )
            # PREARM_CHECK healthy = arming checks pass (MAVLink MAV_SYS_STATUS_SENSOR; MAVSDK's is_armable)
            fault = MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | MAV.MAV_SYS_STATUS_PREARM_CHECK
            health = bits & ~fault if ap.crashed else bits
            mv, ca, pct = self._battery_figures()
            mav.sys_status_send(bits, bits, health, 250, mv, ca, pct, 0, 0, 0, 0, 0, 0)
        elif name == "BATTERY_STATUS":
            mv, ca, pct = self._battery_figures()
            cell = mv // self.config.battery.cells
            volts = [cell] * self.config.battery.cells + [65535] * (10 - self.config.battery.cells)
            mav.battery_status_send(
                0,
                MAV.MAV_BATTERY_FUNCTION_ALL,
                MAV.MAV_BATTERY_TYPE_LIPO,
                32767,
                volts,
                ca,
                int(self._used_mah),
                -1,
                pct,
            )
        elif name == "DISTANCE_SENSOR":
            h = float(q.pos[0, 2] - q.floor_z()[0])
            cm = round(max(0.0, h + 0.01 * self.suite.rng.standard_normal()) * 100.0)
            mav.distance_sensor_send(
                ms,
                10,
                800,
                min(max(cm, 10), 800) if h < 8.0 else 801,
                MAV.MAV_DISTANCE_SENSOR_LASER,
                0,
                MAV.MAV_SENSOR_ROTATION_PITCH_270,
                255,
            )
        elif name == "HOME_POSITION":
            # MAVLink HOME_POSITION: latitude/longitude degE7, altitude mm AMSL, x/y/z local NED
            hp = enu_to_ned(self.home)
            g = self._geodetic(self.home)
            mav.home_position_send(
                *_deg_e7(g), round(g.alt * 1000), *map(float, hp), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._usec()
            )
        elif name == "GPS_GLOBAL_ORIGIN":
            mav.gps_global_origin_send(*_deg_e7(self.origin), round(self.origin.alt * 1000), self._usec())
        elif name == "GLOBAL_POSITION_INT":
            # MAVLink GLOBAL_POSITION_INT: degE7, alt mm AMSL, relative_alt mm above home,
            # NED velocity cm/s, hdg cdeg 0..35999
            g = self._geodetic(self.est_pos)
            v = enu_to_ned(q.vel[0]) * 100.0
            rel = round((float(self.est_pos[2]) - float(self.home[2])) * 1000)
            hdg = round(math.degrees(yaw_enu_to_ned(self.est_yaw)) * 100) % 36000
            mav.global_position_int_send(ms, *_deg_e7(g), round(g.alt * 1000), rel, *(round(float(x)) for x in v), hdg)
        elif name == "VFR_HUD":
            # MAVLink VFR_HUD: m/s, heading deg 0..360, throttle %, alt m AMSL, climb m/s
            vel = q.vel[0]
            heading = round(math.degrees(yaw_enu_to_ned(self.est_yaw))) % 360
            flying = ap.armed and not q.landed[0]
            throttle = 50 if flying else (10 if ap.armed else 0)
            alt = self.origin.alt + float(self.est_pos[2])
            ground = float(math.hypot(vel[0], vel[1]))
            mav.vfr_hud_send(ground, ground, heading, throttle, alt, float(vel[2]))
        elif name == "ALTITUDE":
            # MAVLink ALTITUDE: monotonic/amsl/local/relative/terrain altitudes and bottom clearance, m
            z = float(self.est_pos[2])
            bottom = float(q.pos[0, 2] - q.floor_z()[0])
            amsl = self.origin.alt + z
            mav.altitude_send(self._usec(), amsl, amsl, z, z - float(self.home[2]), amsl - bottom, bottom)
        elif name == "AUTOPILOT_VERSION":
            caps = (
                MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | (
                    MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    if self.ardupilot
                    else MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                )
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            )
            mav.autopilot_version_send(
                caps, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0xC005A000 + self.sysid
            )
        else:
            return False
        return True

    def _geodetic(self, enu: F64) -> Geodetic:
        return enu_to_geodetic(self.origin, float(enu[0]), float(enu[1]), float(enu[2]))

    def _usec(self) -> int:
        return int(self.t * 1e6)

    def _battery(self, dt: float) -> None:
        b = self.config.battery
        if self.autopilot.armed:
            amps = b.idle_current_a if self.quad.landed[0] else b.hover_current_a
            self._used_mah += amps * dt / 3.6

    def _battery_figures(self) -> tuple[int, int, int]:
        b = self.config.battery
        frac = max(0.0, 1.0 - self._used_mah / b.capacity_mah)
        cell_v = 3.5 + 0.7 * frac
        amps = 0.0
        if self.autopilot.armed:
            amps = b.idle_current_a if self.quad.landed[0] else b.hover_current_a
        return int(cell_v * b.cells * 1000), int(amps * 100), round(frac * 100)

    # ---------------------------------------------------------------- inbound
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, self.sysid)

    def handle(self, msg: Any) -> None:
        """Act on one inbound MAVLink message."""
        kind = msg.get_type()
        if kind.startswith(("MISSION_", "PARAM_")):
            if self._for_us(msg) and not self.missions.handle(msg):
                self.params.handle(msg)
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                return
            params = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)]
            if kind == "COMMAND_LONG":
                params += [float(msg.param5), float(msg.param6), float(msg.param7)]
            else:
                params += [float(msg.x), float(msg.y), float(msg.z)]
            try:
                result = self._command(int(msg.command), params)
            except (ValueError, OverflowError) as exc:
                self.link.mav.statustext_send(MAV.MAV_SEVERITY_WARNING, f"Command {msg.command}: {exc}".encode()[:50])
                result = MAV.MAV_RESULT_DENIED
            self.link.mav.command_ack_send(int(msg.command), result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "SET_MODE":
            if not self._for_us(msg):
                return
            if self.ardupilot:
                result = self._set_mode(int(msg.custom_mode), 0)
            else:
                result = self._set_mode((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            self.link.mav.command_ack_send(MAV.MAV_CMD_DO_SET_MODE, result, 0, 0, msg.get_srcSystem(), 0)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg):
                self._setpoint(msg)
        elif kind == "VISION_POSITION_ESTIMATE":
            self._vision_pose(np.array([msg.x, msg.y, msg.z]), float(msg.yaw))
        elif kind == "ODOMETRY":
            w, x, y, z = msg.q
            yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            if all(math.isfinite(v) for v in (msg.x, msg.y, msg.z, yaw)):
                self._vision_pose(np.array([msg.x, msg.y, msg.z]), yaw)
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            if self._for_us(msg):
                self._set_origin(int(msg.latitude), int(msg.longitude), int(msg.altitude))
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.link.mav.timesync_send(int(time.monotonic() * 1e9), msg.ts1)

    def _command(self, cmd: int, p: list[float]) -> int:
        """Execute one command; its parameters may be NaN (see :func:`_whole`).

        Raises:
            ValueError: a parameter the command needs is missing (NaN) or out of range.
        """
        ap, q = self.autopilot, self.quad
        landed = bool(q.landed[0])
        if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _whole(p[0], "param1 (arm)")
            force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
            r = ap.arm(self.t, landed, force) if arm == 1 else ap.disarm(landed, force)
        elif cmd == MAV.MAV_CMD_NAV_TAKEOFF:
            r = ap.takeoff(self.t, self.est_pos, self.est_yaw, p[6])
        elif cmd == MAV.MAV_CMD_NAV_LAND:
            r = ap.land(self.est_pos, self.est_yaw)
        elif cmd == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            r = ap.return_to_launch(self.est_pos, self.est_yaw)
        elif cmd == MAV.MAV_CMD_NAV_LOITER_UNLIM:
            r = ap.set_mode(Mode.HOLD, self.t, self.est_pos, self.est_yaw)
        elif cmd == MAV.MAV_CMD_DO_SET_MODE:
            # param1 base mode, param2 PX4 main mode (ArduPilot: custom mode), param3 PX4 sub mode
            if not _whole(p[0], "param1 (base mode)") & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return MAV.MAV_RESULT_UNSUPPORTED
            sub = _whole(p[2], "param3 (sub mode)") if math.isfinite(p[2]) else 0
            return self._set_mode(_whole(p[1], "param2 (main mode)"), sub)
        elif cmd == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            # param1 message id, param2 interval us (0: default, -1: off)
            name = _NAMES.get(_whole(p[0], "param1 (message id)"))
            if name is None:
                return MAV.MAV_RESULT_UNSUPPORTED
            us = p[1]
            if not math.isfinite(us):
                raise ValueError("param2 (interval) must be a number")
            self._rates[name] = DEFAULT_RATES[name] if us == 0 else (0.0 if us < 0 else 1e6 / us)
            self._next[name] = self.t
            return MAV.MAV_RESULT_ACCEPTED
        elif cmd == MAV.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _whole(p[0], "param1 (message id)")
            name = _NAMES.get(msg_id) or _ON_REQUEST.get(msg_id, "")
            return MAV.MAV_RESULT_ACCEPTED if name and self.send(name) else MAV.MAV_RESULT_UNSUPPORTED
        elif cmd == MAV.MAV_CMD_GET_HOME_POSITION:
            self.send("HOME_POSITION")
            return MAV.MAV_RESULT_ACCEPTED
        elif cmd == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send("AUTOPILOT_VERSION")
            return MAV.MAV_RESULT_ACCEPTED
        else:
            return MAV.MAV_RESULT_UNSUPPORTED
        return _RESULT[r]

    def _set_mode(self, main: int, sub: int) -> int:
        """Switch to PX4 ``(main, sub)``, or (ArduPilot profile) ArduCopter custom mode ``main``."""
        if self.ardupilot:
            mode = ARDU_TO_MODE.get(main)
            if mode == Mode.HOLD:
                self._ardu_hold = main
        else:
            mode = mode_from_px4(main, sub)
        if mode is None:
            return MAV.MAV_RESULT_UNSUPPORTED
        ap = self.autopilot
        if mode == Mode.TAKEOFF:
            return _RESULT[ap.takeoff(self.t, self.est_pos, self.est_yaw, None)]
        if mode == Mode.LAND:
            return _RESULT[ap.land(self.est_pos, self.est_yaw)]
        return _RESULT[ap.set_mode(mode, self.t, self.est_pos, self.est_yaw)]

    def _setpoint(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        body = frame in (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED, MAV.MAV_FRAME_BODY_FRD)
        if frame not in (MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_OFFSET_NED) and not body:
            self.link.mav.statustext_send(MAV.MAV_SEVERITY_WARNING, f"Offboard: frame {frame} unsupported".encode())
            return
        yaw_ned = yaw_enu_to_ned(self.est_yaw)
        c, s = math.cos(yaw_ned), math.sin(yaw_ned)

        def to_local(v: F64) -> F64:
            return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]) if body else v

        yaw_rate = None if mask & _IGNORE_YAW_RATE else yaw_rate_ned_to_enu(float(msg.yaw_rate))
        yaw = None if mask & _IGNORE_YAW else yaw_ned_to_enu(float(msg.yaw))
        if (mask & _IGNORE_VEL) != _IGNORE_VEL:
            used = [not mask & (1 << (3 + i)) for i in range(3)]
            v = np.nan_to_num(np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)) * np.array(used, dtype=np.float64)
            world = ned_to_enu(to_local(v))
            sp = Setpoint(SetpointKind.VELOCITY, tuple(map(float, world)), yaw_rate, yaw)
        elif (mask & _IGNORE_POS) != _IGNORE_POS:
            p = np.nan_to_num(np.array([msg.x, msg.y, msg.z], dtype=np.float64))
            if body or frame == MAV.MAV_FRAME_LOCAL_OFFSET_NED:
                p = enu_to_ned(self.est_pos) + to_local(p)
            sp = Setpoint(SetpointKind.POSITION, tuple(map(float, ned_to_enu(p))), yaw_rate, yaw)
        else:
            sp = Setpoint(SetpointKind.VELOCITY, (0.0, 0.0, 0.0), yaw_rate, yaw)
        if not all(math.isfinite(x) for x in sp.vector):
            return
        self.autopilot.setpoint(sp, self.t)

    def _vision_pose(self, p_ned: F64, yaw_ned: float) -> None:
        if not (np.all(np.isfinite(p_ned)) and math.isfinite(yaw_ned)):
            return
        pos = ned_to_enu(p_ned)
        yaw = yaw_ned_to_enu(yaw_ned)
        self._vision = (pos, yaw, self.t)
        self._est_err = pos - self.quad.pos[0]
        self._yaw_err = _wrap(yaw - float(self.quad.yaw[0]))

    def _set_origin(self, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
        """SET_GPS_GLOBAL_ORIGIN: move the geodetic origin of the local frame (PX4's EKF origin)."""
        lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(f"SET_GPS_GLOBAL_ORIGIN: latitude {lat} / longitude {lon} out of range")
        self.origin = Geodetic(lat, lon, alt_mm / 1000.0)
        self.send("GPS_GLOBAL_ORIGIN")
        self.send("HOME_POSITION")


_RESULT = {
    CommandResult.ACCEPTED: MAV.MAV_RESULT_ACCEPTED,
    CommandResult.TEMPORARILY_REJECTED: MAV.MAV_RESULT_TEMPORARILY_REJECTED,
    CommandResult.DENIED: MAV.MAV_RESULT_DENIED,
    CommandResult.UNSUPPORTED: MAV.MAV_RESULT_UNSUPPORTED,
    CommandResult.FAILED: MAV.MAV_RESULT_FAILED,
}


def _whole(x: float, what: str) -> int:
    """A command parameter that must be a whole number.

    Raises:
        ValueError: naming ``what`` when it is NaN or infinite (MAVSDK's "unused").
    """
    if not math.isfinite(x):
        raise ValueError(f"{what} must be a number, got {x}")
    return round(x)


def _deg_e7(g: Geodetic) -> tuple[int, int]:
    return round(g.lat * 1e7), round(g.lon * 1e7)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
