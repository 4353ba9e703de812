"""MAVLink autopilot client: the onboard agent's one door to PX4, ArduPilot or the SITL vehicle.

The agent talks to the flight controller the way a companion computer does: it waits for
the autopilot's heartbeat, arms, switches to offboard (PX4) or guided (ArduPilot), streams
velocity and yaw-rate setpoints continuously (PX4 drops out of offboard when setpoints stop
for 0.5 s, so a background thread re-sends the latest one at ``setpoint_rate_hz``), lands,
disarms, reads telemetry and feeds the SLAM pose back as ``VISION_POSITION_ESTIMATE``.

Everything the rest of the agent sees is in the world ENU frame (z up, yaw CCW from +x).
MAVLink's LOCAL_NED appears only inside this module, converted with :mod:`coopsar.frames`.

Rules it follows, with their sources:

* Offboard entry: the setpoint stream runs ``offboard_lead_s`` (> 1 s) before the switch;
  PX4 "enables offboard control only after receiving the signal for more than a second"
  (docs.px4.io, "Offboard Mode").
* Command protocol (mavlink.io/en/services/command.html): a command is re-sent with an
  incremented ``confirmation`` when no COMMAND_ACK arrives; MAV_RESULT_TEMPORARILY_REJECTED
  is retried after a backoff (doubling from ``reject_backoff_s``) up to ``command_retries``
  times, then :class:`AutopilotError` says it gave up; MAV_RESULT_IN_PROGRESS means the
  command runs, so the client waits (up to ``in_progress_timeout_s``) for the final ack
  instead of re-sending it.
* Target pinning: the first autopilot heartbeat (or ``target_system`` /
  ``target_component`` when configured) fixes the system and component this client
  commands; heartbeats, telemetry and acks from any other system are ignored, so a second
  vehicle on the network can neither take over the link nor feed it its telemetry.
* Heartbeat loss (MAVLink heartbeat service, mavlink.io/en/services/heartbeat.html: a
  component is lost when its 1 Hz heartbeat stops for a few intervals): after
  ``heartbeat_loss_s`` without the pinned autopilot's heartbeat the client
  stops commanding (the setpoint stream pauses, :meth:`Autopilot.command` raises, setpoints
  are only recorded), sets :attr:`Autopilot.link_lost` and calls the
  :meth:`Autopilot.on_link_change` callbacks. Recovery: when heartbeats return the
  callbacks fire again with ``lost=False`` but streaming is *not* resumed on its own, since
  the autopilot has meanwhile run its own offboard-loss failsafe (PX4: hold, then land);
  the caller reads :meth:`Autopilot.telemetry` and, to fly on, calls
  :meth:`Autopilot.start_offboard` again.
* ArduPilot (firmware from the heartbeat's ``autopilot``): GUIDED is the offboard mode;
  ArduCopter ignores velocity setpoints on the ground, so :meth:`Autopilot.start_offboard`
  follows GUIDED with MAV_CMD_NAV_TAKEOFF to ``guided_takeoff_alt`` and waits for it
  (ardupilot.org, "Copter Commands in Guided Mode"); flying without GPS needs an EKF origin,
  so :meth:`Autopilot.connect` sends SET_GPS_GLOBAL_ORIGIN (``gps_origin``) first
  (ardupilot.org, "Non-GPS Navigation").
* Streams: on connect it asks for what it reads with MAV_CMD_SET_MESSAGE_INTERVAL
  (``message_rates``), as the MAVLink message-interval protocol describes
  (mavlink.io/en/services/telemetry.html).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from coopsar import mavsign
from coopsar.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu, yaw_rate_enu_to_ned

log = logging.getLogger(__name__)

#: PX4 custom modes as (main, sub), from PX4's ``px4_custom_mode.h``.
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
_ID = mavlink
#: Telemetry this client reads, with the rate (Hz) it asks for on connect.
DEFAULT_MESSAGE_RATES: dict[int, float] = {
    _ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    _ID.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    _ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 10.0,
    _ID.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
    _ID.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _ID.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}
#: ArduCopter flight modes (``custom_mode`` numbers).
ARDUPILOT_MODES: dict[str, int] = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
#: The mode names the agent asks for, per firmware: offboard control, hold, land, return.
ROLE_MODES: dict[str, dict[str, str]] = {
    "px4": {"offboard": "OFFBOARD", "hold": "HOLD", "land": "LAND", "rtl": "RTL"},
    "ardupilot": {"offboard": "GUIDED", "hold": "BRAKE", "land": "LAND", "rtl": "RTL"},
}

#: Velocity + yaw-rate only: ignore position, acceleration and yaw.
#: Offboard switches refused as DENIED that :meth:`Autopilot.start_offboard` asks again, each
#: after another ``offboard_lead_s`` of streaming.
OFFBOARD_ATTEMPTS = 3

VELOCITY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)

LANDED_STATES = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}


class AutopilotError(RuntimeError):
    """The autopilot did not answer, or refused a command (the message says which)."""


class CommandRefused(AutopilotError):
    """The autopilot answered a command with a final refusal (``result``, a ``MAV_RESULT``)."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result


class AutopilotLinkLost(AutopilotError):
    """The pinned autopilot's heartbeat stopped: commanding is suspended until it returns."""


@dataclass(frozen=True)
class AutopilotConfig:
    """How to reach and drive one flight controller.

    Attributes:
        address: pymavlink connection string, e.g. ``udpin:127.0.0.1:14540`` (listen, as
            PX4's offboard API port), ``udpout:127.0.0.1:14580`` or ``/dev/ttyACM0``.
        source_system: our MAVLink system id (the companion computer shares the vehicle's
            system id on a real airframe; 1 is PX4's default).
        source_component: our component id (``MAV_COMP_ID_ONBOARD_COMPUTER``).
        target_system: the autopilot's system id to command; ``None``: the first autopilot
            heartbeat's, pinned from then on.
        target_component: the autopilot's component id; ``None``: the pinned heartbeat's.
        heartbeat_timeout_s: how long :meth:`Autopilot.connect` waits for a heartbeat.
        heartbeat_loss_s: seconds without the pinned heartbeat before the link counts as
            lost (1.5 heartbeat intervals); wall seconds, longer in proportion when
            ``time_scale`` < 1, never shorter when the vehicle runs faster than real time.
        command_timeout_s: wait for one ``COMMAND_ACK`` before re-sending.
        command_retries: sends of one command (no ack, or TEMPORARILY_REJECTED) before giving up.
        reject_backoff_s: first wait after a TEMPORARILY_REJECTED, vehicle seconds; doubles per retry.
        in_progress_timeout_s: after MAV_RESULT_IN_PROGRESS, how long to wait for the final ack.
        setpoint_rate_hz: setpoint stream rate in vehicle time (PX4 needs more than 2 Hz;
            10 Hz or more is the documented requirement for offboard).
        setpoint_max_age_s: when set, the stream sends a zero velocity (hover) instead of a
            setpoint its caller has not renewed for this long, vehicle seconds: a stalled
            control loop (ticks of up to 3 s on a loaded machine) must not leave the
            vehicle flying its last velocity blind; the brake's response time assumes a
            fresh command every tick. ``None``: the last setpoint is streamed for ever.
        offboard_lead_s: setpoint stream before the switch into offboard, vehicle seconds
            (PX4 accepts OFFBOARD only after more than 1 s of stream; 0.2 s of margin).
        time_scale: vehicle seconds per wall second (a SITL run faster than real time);
            the stream rate and the timeouts scale with it.
        guided_takeoff_alt: ArduPilot: height of the NAV_TAKEOFF that follows the switch to
            GUIDED on the ground, m (the caller's velocity climb continues from there).
        gps_origin: ArduPilot: (lat deg, lon deg, alt m AMSL) sent as SET_GPS_GLOBAL_ORIGIN on
            connect; ``None``: not sent.
        message_rates: telemetry rates (Hz) asked for on connect with
            ``MAV_CMD_SET_MESSAGE_INTERVAL`` (:data:`DEFAULT_MESSAGE_RATES`): position and
            attitude at 30 Hz, the land detector's EXTENDED_SYS_STATE at 10 Hz rather than
            PX4's default (touchdown times known to 0.1 s), the rangefinder at 10 Hz,
            battery at 1 Hz.
        signing_key: 32-byte MAVLink 2 signing key (:mod:`coopsar.mavsign`): every frame
            sent is signed and only correctly signed frames are heard; None: unsigned.
        allow_unsigned: with a key, still accept unsigned frames (never a bad signature).
    """

    address: str
    source_system: int = 1
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int | None = None
    target_component: int | None = None
    heartbeat_timeout_s: float = 30.0
    heartbeat_loss_s: float = 1.5
    command_timeout_s: float = 1.0
    command_retries: int = 5
    reject_backoff_s: float = 0.2
    in_progress_timeout_s: float = 10.0
    setpoint_rate_hz: float = 20.0
    setpoint_max_age_s: float | None = None
    offboard_lead_s: float = 1.2
    time_scale: float = 1.0
    guided_takeoff_alt: float = 0.5
    gps_origin: tuple[float, float, float] | None = (47.397742, 8.545594, 488.0)
    message_rates: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_MESSAGE_RATES))
    signing_key: bytes | None = field(default=None, repr=False)
    allow_unsigned: bool = False

    def __post_init__(self) -> None:
        for name in ("heartbeat_loss_s", "command_timeout_s", "time_scale", "setpoint_rate_hz"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AutopilotConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.command_retries < 1:
            raise ValueError(f"AutopilotConfig.command_retries must be >= 1, got {self.command_retries}")
        if self.setpoint_max_age_s is not None and not self.setpoint_max_age_s > 0.0:
            raise ValueError(f"AutopilotConfig.setpoint_max_age_s must be > 0 or None, got {self.setpoint_max_age_s}")


@dataclass(frozen=True)
class Telemetry:
    """The latest vehicle state, in the world ENU frame.

    Attributes:
        position: ENU metres (from ``LOCAL_POSITION_NED``), ``nan`` until received.
        velocity: ENU m/s.
        yaw: radians CCW from +x; ``roll``, ``pitch`` radians as ``ATTITUDE`` reports them.
        yaw_rate: rad/s CCW.
        armed: from the heartbeat's safety-armed flag.
        mode: flight mode name (``OFFBOARD``, ``AUTO.LAND`` style for PX4; ArduPilot names).
        landed_state: ``on_ground``, ``in_air``, ``takeoff``, ``landing`` or ``undefined``.
        battery_remaining: percent, or ``-1`` when unknown; ``voltage`` volts.
        distance_bottom: downward range sensor reading, metres (``nan`` if none).
        vehicle_time_s: the vehicle's ``time_boot_ms`` of the latest position, seconds.
        heartbeat_age_s: wall seconds since the last heartbeat.
        crashed: the vehicle reported a critical/emergency system state.
    """

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    yaw: float
    roll: float
    pitch: float
    yaw_rate: float
    armed: bool
    mode: str
    landed_state: str
    battery_remaining: int
    voltage: float
    distance_bottom: float
    vehicle_time_s: float
    heartbeat_age_s: float
    crashed: bool

    @property
    def landed(self) -> bool:
        return self.landed_state == "on_ground"

    @property
    def in_air(self) -> bool:
        return self.landed_state in ("in_air", "takeoff", "landing")


@dataclass
class _State:
    position: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    velocity: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw_rate: float = 0.0
    armed: bool = False
    mode: str = "UNKNOWN"
    landed_state: str = "undefined"
    battery_remaining: int = -1
    voltage: float = float("nan")
    distance_bottom: float = float("nan")
    vehicle_time_s: float = 0.0
    heartbeat_wall: float = 0.0
    crashed: bool = False


@dataclass(frozen=True)
class VelocitySetpoint:
    """A world-frame velocity command: ENU m/s and a CCW yaw rate, rad/s."""

    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate: float = 0.0


class Autopilot:
    """A MAVLink client for one vehicle.

    A receiver thread keeps :meth:`telemetry` current and collects ``COMMAND_ACK``; a
    streamer thread sends a 1 Hz companion heartbeat and, while streaming is on, the latest
    velocity setpoint at ``setpoint_rate_hz``. Use as a context manager or call
    :meth:`close`.

    Args:
        config: the connection and timing settings.
        connection: an already open pymavlink connection (tests); default opens
            ``config.address``.
    """

    def __init__(self, config: AutopilotConfig, connection: mavutil.mavfile | None = None) -> None:
        self.config = config
        self.conn = connection or mavutil.mavlink_connection(
            config.address,
            source_system=config.source_system,
            source_component=config.source_component,
            dialect="common",
            autoreconnect=True,
        )
        if config.signing_key is not None:
            self._sign(config.signing_key, config.allow_unsigned)
        self.target_system = config.target_system or 0
        self.target_component = config.target_component or 0
        self.firmware = "px4"
        self.link_lost = False
        self._state = _State()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._acks: dict[int, tuple[int, int]] = {}  # command -> (result, arrival count)
        self._ack_count = 0
        self._on_link: list[Callable[[bool, float], None]] = []
        self._ack_cond = threading.Condition(self._lock)
        self._heartbeat_event = threading.Event()
        self._setpoint = VelocitySetpoint()
        self._setpoint_wall = time.monotonic()
        self._stale = False
        self.offboard_retries = 0  # offboard switches refused and asked again (see start_offboard)
        self._last_stream_send: float | None = None
        self._stream_gap_max = 0.0  # longest interval between streamed setpoints since last asked, wall s
        self.stale_setpoints = 0  # times the stream fell back to a hover (see setpoint_max_age_s)
        self._streaming = False
        self._stop = threading.Event()
        self._on_message: list[Callable[[object], None]] = []
        self._rx = threading.Thread(target=self._receive_loop, name="mavlink-rx", daemon=True)
        self._tx = threading.Thread(target=self._stream_loop, name="mavlink-tx", daemon=True)
        self._rx.start()
        self._tx.start()

    def _sign(self, key: bytes, allow_unsigned: bool) -> None:
        """Sign from the first frame: pymavlink starts a connection in MAVLink 1 (which cannot
        sign) and swaps in a fresh, unsigned MAVLink 2 codec on the first v2 frame it hears,
        so the v2 codec is put in place now, signing installed, and the swap switched off."""
        old = self.conn.mav
        mav2 = mavlink.MAVLink(
            self.conn, srcSystem=self.config.source_system, srcComponent=self.config.source_component
        )
        mav2.robust_parsing = old.robust_parsing
        self.conn.mav = mav2
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False
        mavsign.install(mav2, key, allow_unsigned)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Autopilot:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the threads and close the connection."""
        self._stop.set()
        for t in (self._tx, self._rx):
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        with contextlib.suppress(OSError):
            self.conn.close()

    def connect(self, timeout_s: float | None = None) -> None:
        """Wait for the autopilot's heartbeat and learn its ids and firmware.

        Raises:
            AutopilotError: when no autopilot heartbeat arrives in time.
        """
        wait = self.config.heartbeat_timeout_s if timeout_s is None else timeout_s
        if not self._heartbeat_event.wait(wait):
            hint = " (signing on: does the vehicle use the same MAVLink key?)" if self.config.signing_key else ""
            raise AutopilotError(f"no autopilot heartbeat on {self.config.address} within {wait:.0f} s{hint}")
        if self.firmware == "ardupilot" and self.config.gps_origin is not None:
            lat, lon, alt = self.config.gps_origin
            self._send(
                self.conn.mav.set_gps_global_origin_encode(
                    self.target_system, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0
                )
            )
        for msg_id, hz in self.config.message_rates.items():
            # An autopilot that keeps its own rates still works, only with coarser timing.
            with contextlib.suppress(AutopilotError):
                self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, retries=2)

    @property
    def connected(self) -> bool:
        """A heartbeat has been seen and the link is not lost."""
        return self._heartbeat_event.is_set() and not self.link_lost

    def on_link_change(self, callback: Callable[[bool, float], None]) -> None:
        """Call ``callback(lost, heartbeat_age_s)`` when the heartbeat is lost and when it returns.

        Called from the streamer thread; keep it short (queue an alert, set a flag).
        """
        self._on_link.append(callback)

    def _check_link(self) -> None:
        """Declare the link lost / regained from the pinned heartbeat's age (streamer thread)."""
        if not self._heartbeat_event.is_set():
            return
        with self._lock:
            age = time.monotonic() - self._state.heartbeat_wall
        # Wall seconds: heartbeat_loss_s, stretched for a vehicle slower than real time but never
        # shortened for a faster one (a loaded machine's SITL pacing jitter is not a lost link).
        lost = age > self.config.heartbeat_loss_s / min(self.config.time_scale, 1.0)
        if lost == self.link_lost:
            return
        self.link_lost = lost
        if lost:
            self._streaming = False  # stop commanding: the autopilot runs its own failsafe
        for cb in self._on_link:
            try:
                cb(lost, age)
            except Exception:  # a faulty observer must not kill the streamer
                log.exception("autopilot link callback failed")

    def on_message(self, callback: Callable[[object], None]) -> None:
        """Call ``callback(msg)`` from the receiver thread for every message received."""
        self._on_message.append(callback)

    # ------------------------------------------------------------------ receive
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):
                time.sleep(0.05)
                continue
            if msg is None:
                continue
            self._handle(msg)
            for cb in self._on_message:
                cb(msg)

    def _from_target(self, msg: object) -> bool:
        """Whether ``msg`` comes from the pinned autopilot (pinning it on its first heartbeat)."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.get_type() == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return False
            if self.target_system == 0:
                self.target_system = src
            if self.target_component == 0 and src == self.target_system:
                self.target_component = comp
            return src == self.target_system and comp == self.target_component
        return self.target_system != 0 and src == self.target_system

    def _handle(self, msg: object) -> None:
        kind = msg.get_type()
        with self._lock:
            if not self._from_target(msg):
                return
            s = self._state
            if kind == "HEARTBEAT":
                self.firmware = "ardupilot" if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"
                s.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                s.mode = self._mode_name(msg.custom_mode, msg.base_mode)
                s.crashed = msg.system_status in (mavlink.MAV_STATE_EMERGENCY, mavlink.MAV_STATE_FLIGHT_TERMINATION)
                s.heartbeat_wall = time.monotonic()
                self._heartbeat_event.set()
            elif kind == "LOCAL_POSITION_NED":
                s.position = ned_to_enu([msg.x, msg.y, msg.z])
                s.velocity = ned_to_enu([msg.vx, msg.vy, msg.vz])
                s.vehicle_time_s = msg.time_boot_ms / 1000.0
            elif kind == "ATTITUDE":
                s.yaw = yaw_ned_to_enu(msg.yaw)
                s.roll, s.pitch = float(msg.roll), float(msg.pitch)
                s.yaw_rate = -float(msg.yawspeed)
            elif kind == "EXTENDED_SYS_STATE":
                s.landed_state = LANDED_STATES.get(msg.landed_state, "undefined")
            elif kind == "SYS_STATUS":
                s.battery_remaining = int(msg.battery_remaining)
                if msg.voltage_battery not in (0, 65535):
                    s.voltage = msg.voltage_battery / 1000.0
            elif kind == "BATTERY_STATUS":
                s.battery_remaining = int(msg.battery_remaining)
            elif kind == "DISTANCE_SENSOR":
                if msg.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270:
                    s.distance_bottom = msg.current_distance / 100.0
            elif kind == "COMMAND_ACK":
                self._ack_count += 1
                self._acks[msg.command] = (int(msg.result), self._ack_count)
                self._ack_cond.notify_all()

    def _mode_name(self, custom_mode: int, base_mode: int) -> str:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        if self.firmware == "ardupilot":
            names = {v: k for k, v in ARDUPILOT_MODES.items()}
            return names.get(custom_mode, f"MODE_{custom_mode}")
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or m != 4):
                return name
        return f"PX4_{main}_{sub}"

    def telemetry(self) -> Telemetry:
        """A snapshot of the latest state (ENU)."""
        with self._lock:
            s = self._state
            return Telemetry(
                position=s.position.copy(),
                velocity=s.velocity.copy(),
                yaw=s.yaw,
                roll=s.roll,
                pitch=s.pitch,
                yaw_rate=s.yaw_rate,
                armed=s.armed,
                mode=s.mode,
                landed_state=s.landed_state,
                battery_remaining=s.battery_remaining,
                voltage=s.voltage,
                distance_bottom=s.distance_bottom,
                vehicle_time_s=s.vehicle_time_s,
                heartbeat_age_s=time.monotonic() - s.heartbeat_wall if s.heartbeat_wall else math.inf,
                crashed=s.crashed,
            )

    def wait_for(self, predicate: Callable[[Telemetry], bool], timeout_s: float, what: str) -> Telemetry:
        """Poll telemetry until ``predicate`` holds (vehicle seconds scaled to wall).

        Raises:
            AutopilotError: naming ``what`` when it does not hold in time.
        """
        deadline = time.monotonic() + timeout_s / self.config.time_scale
        while time.monotonic() < deadline:
            tel = self.telemetry()
            if predicate(tel):
                return tel
            time.sleep(0.01)
        raise AutopilotError(f"timed out after {timeout_s:.1f} s waiting for {what}")

    # ------------------------------------------------------------------ send
    def _send(self, msg: object) -> None:
        with self._send_lock:
            self.conn.mav.send(msg)

    def command(self, command: int, *params: float, wait_ack: bool = True, retries: int | None = None) -> int:
        """Send ``COMMAND_LONG`` and wait for its final ``COMMAND_ACK`` (see the module docstring).

        No ack: re-sent (``confirmation`` + 1). TEMPORARILY_REJECTED: re-sent after a
        doubling backoff. IN_PROGRESS: waited on, not re-sent.

        Returns:
            The ``MAV_RESULT`` received.
        Raises:
            AutopilotLinkLost: the autopilot's heartbeat is lost (nothing is sent).
            AutopilotError: no ack after ``command_retries`` sends, still rejected after
                that many tries, no final ack after IN_PROGRESS, or any other refusal;
                the message names the command and the ``MAV_RESULT``.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        name = _cmd_name(command)
        tries = self.config.command_retries if retries is None else retries
        scale = self.config.time_scale
        backoff = self.config.reject_backoff_s
        rejected = 0
        for attempt in range(tries):
            if self.link_lost:
                raise AutopilotLinkLost(f"{name} not sent: autopilot heartbeat lost")
            with self._lock:
                seen = self._ack_count
            self._send(
                self.conn.mav.command_long_encode(
                    self.target_system, self.target_component, command, min(attempt, 255), *p
                )
            )
            if not wait_ack:
                return mavlink.MAV_RESULT_ACCEPTED
            result = self._await_ack(command, seen, self.config.command_timeout_s / scale)
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                result = self._await_final(command, name)
            if result is None:
                continue
            if result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                rejected += 1
                if attempt + 1 < tries:
                    self._stop.wait(backoff / scale)
                    backoff *= 2.0
                continue
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise CommandRefused(f"{name} refused by the autopilot: {_result_name(result)}", result)
            return result
        if rejected:
            raise AutopilotError(f"{name} gave up: MAV_RESULT_TEMPORARILY_REJECTED {rejected} of {tries} tries")
        raise AutopilotError(f"no COMMAND_ACK for {name} after {tries} tries")

    def _await_ack(self, command: int, seen: int, timeout_wall: float) -> int | None:
        """The first ack for ``command`` newer than arrival count ``seen`` (None on timeout)."""
        with self._ack_cond:
            ok = self._ack_cond.wait_for(
                lambda: command in self._acks and self._acks[command][1] > seen, timeout=timeout_wall
            )
            return self._acks[command][0] if ok else None

    def _await_final(self, command: int, name: str) -> int:
        """After IN_PROGRESS: wait (without re-sending) for the ack that ends the command.

        Raises:
            AutopilotError: no final ack within ``in_progress_timeout_s``, or the link was lost.
        """
        deadline = time.monotonic() + self.config.in_progress_timeout_s / self.config.time_scale
        result = mavlink.MAV_RESULT_IN_PROGRESS
        while result == mavlink.MAV_RESULT_IN_PROGRESS:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or self.link_lost:
                raise AutopilotError(f"{name} stayed MAV_RESULT_IN_PROGRESS without a final COMMAND_ACK")
            with self._lock:
                seen = self._acks[command][1]
            got = self._await_ack(command, seen, min(remaining, 0.1))
            result = mavlink.MAV_RESULT_IN_PROGRESS if got is None else got
        return result

    def arm(self, force: bool = False) -> None:
        """Arm the motors (``MAV_CMD_COMPONENT_ARM_DISARM``) and wait until the heartbeat says so."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)
        self.wait_for(lambda t: t.armed, 5.0, "the vehicle to report armed")

    def disarm(self, force: bool = False) -> None:
        """Disarm the motors and wait until the heartbeat says so."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)
        self.wait_for(lambda t: not t.armed, 5.0, "the vehicle to report disarmed")

    def set_mode(self, role: str) -> None:
        """Switch flight mode by role: ``offboard`` (PX4 OFFBOARD / ArduPilot GUIDED), ``hold``, ``land``, ``rtl``.

        Raises:
            ValueError: for an unknown role.
        """
        if role not in ROLE_MODES["px4"]:
            raise ValueError(f"unknown mode role {role!r}; expected one of {sorted(ROLE_MODES['px4'])}")
        name = ROLE_MODES[self.firmware][role]
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.firmware == "ardupilot":
            self.command(mavlink.MAV_CMD_DO_SET_MODE, flag, ARDUPILOT_MODES[name])
        else:
            main, sub = PX4_MODES[name]
            self.command(mavlink.MAV_CMD_DO_SET_MODE, flag, main, sub)

    def start_offboard(self, takeoff: bool = True) -> None:
        """Stream a zero setpoint for ``offboard_lead_s``, then switch to offboard.

        PX4 "enables offboard control only after receiving the signal for more than a
        second" (docs.px4.io, "Offboard Mode"), so the stream runs at least that long
        (vehicle time) before the mode switch.

        Args:
            takeoff: ArduPilot on the ground: also take off with NAV_TAKEOFF to
                ``guided_takeoff_alt`` and block until it is done. The onboard loop passes
                ``False`` and flies the take-off across its own ticks (:meth:`takeoff`),
                because a blocked loop feeds the vehicle no vision pose and the altitude
                filter no frame for seconds (the vehicle then climbed on its drifting SLAM
                estimate, and the filter's first update after the gap invented a floor level).
        """
        self.set_velocity((0.0, 0.0, 0.0), 0.0)
        self._streaming = True
        for attempt in range(OFFBOARD_ATTEMPTS):
            time.sleep(self.config.offboard_lead_s / self.config.time_scale)
            try:
                self.set_mode("offboard")
                break
            except CommandRefused as e:
                # PX4 refuses while its setpoint signal is younger than a second; a stream
                # thread starved of CPU (a loaded companion computer) resets that clock
                if e.result != mavlink.MAV_RESULT_DENIED or attempt + 1 == OFFBOARD_ATTEMPTS:
                    raise
                self.offboard_retries += 1
                log.warning(
                    "offboard refused (%s); streaming another %.1f s before asking again",
                    e,
                    self.config.offboard_lead_s,
                )
        tel = self.wait_for(lambda t: t.mode in ("OFFBOARD", "GUIDED"), 5.0, "offboard mode")
        if takeoff and self.firmware == "ardupilot" and tel.landed:
            self._guided_takeoff(tel)

    def _guided_takeoff(self, tel: Telemetry) -> None:
        """ArduCopter ignores velocity on the ground: take off with NAV_TAKEOFF and wait for it."""
        alt = self.config.guided_takeoff_alt
        z0 = float(tel.position[2])
        self.takeoff(alt)
        self.wait_for(
            lambda t: t.in_air and float(t.position[2]) >= z0 + 0.9 * alt, 20.0, "the GUIDED take-off to complete"
        )

    def takeoff(self, altitude: float) -> None:
        """Command ``MAV_CMD_NAV_TAKEOFF`` to ``altitude`` metres above the take-off point (world z)."""
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude)

    def land(self) -> None:
        """Stop streaming and switch to land mode (``MAV_CMD_NAV_LAND`` on PX4-style vehicles)."""
        self._streaming = False
        self.set_mode("land")

    def hold(self) -> None:
        """Stop streaming and switch to hold (position hold / brake)."""
        self._streaming = False
        self.set_mode("hold")

    def return_to_launch(self) -> None:
        """Stop streaming and switch to return-to-launch."""
        self._streaming = False
        self.set_mode("rtl")

    def set_velocity(self, velocity_enu: ArrayLike, yaw_rate: float) -> None:
        """Set the streamed setpoint: ENU velocity (m/s) and CCW yaw rate (rad/s).

        It is sent at once and then re-sent by the streamer while offboard is active.
        """
        v = np.asarray(velocity_enu, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(v)) or not math.isfinite(yaw_rate):
            raise ValueError(f"non-finite setpoint: velocity={v.tolist()} yaw_rate={yaw_rate}")
        self._setpoint = VelocitySetpoint(velocity=tuple(float(x) for x in v), yaw_rate=float(yaw_rate))
        self._setpoint_wall = time.monotonic()
        if not self.link_lost:  # lost: recorded only; nothing is commanded to a silent autopilot
            self._send_setpoint(self._setpoint)

    def set_body_velocity(self, forward: float, left: float, up: float, yaw_rate: float) -> None:
        """Set a body-frame (forward, left, up) velocity, rotated to ENU with the current yaw."""
        yaw = self.telemetry().yaw
        c, s = math.cos(yaw), math.sin(yaw)
        self.set_velocity((c * forward - s * left, s * forward + c * left, up), yaw_rate)

    def _send_setpoint(self, sp: VelocitySetpoint) -> None:
        vn = enu_to_ned(sp.velocity)
        boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self._send(
            self.conn.mav.set_position_target_local_ned_encode(
                boot_ms,
                self.target_system,
                self.target_component,
                mavlink.MAV_FRAME_LOCAL_NED,
                VELOCITY_TYPE_MASK,
                0.0,
                0.0,
                0.0,
                float(vn[0]),
                float(vn[1]),
                float(vn[2]),
                0.0,
                0.0,
                0.0,
                0.0,
                yaw_rate_enu_to_ned(sp.yaw_rate),
            )
        )

    def stream(self, enabled: bool) -> None:
        """Turn the background setpoint stream on or off (``start_offboard`` turns it on).

        While the link is lost the stream stays off whatever is asked.
        """
        self._streaming = enabled and not self.link_lost

    @property
    def setpoint(self) -> VelocitySetpoint:
        return replace(self._setpoint)

    def send_vision_pose(self, position_enu: ArrayLike, yaw: float, roll: float = 0.0, pitch: float = 0.0) -> None:
        """Send the SLAM pose as ``VISION_POSITION_ESTIMATE`` (ENU in, NED on the wire).

        Args:
            position_enu: world position, metres.
            yaw: world yaw, radians CCW from +x.
            roll, pitch: radians, in the autopilot's own convention (as ``ATTITUDE`` reports).
        """
        p = enu_to_ned(position_enu)
        usec = int(time.time() * 1e6)
        self._send(
            self.conn.mav.vision_position_estimate_encode(
                usec, float(p[0]), float(p[1]), float(p[2]), float(roll), float(pitch), yaw_enu_to_ned(yaw)
            )
        )

    def _stream_loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with contextlib.suppress(OSError):
                    self._send(
                        self.conn.mav.heartbeat_encode(
                            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                        )
                    )
                next_hb = now + 1.0 / self.config.time_scale
            self._check_link()
            if self._streaming and self._heartbeat_event.is_set() and not self.link_lost:
                with contextlib.suppress(OSError):
                    self._send_setpoint(self._fresh_setpoint(now))
                if self._last_stream_send is not None:
                    self._stream_gap_max = max(self._stream_gap_max, now - self._last_stream_send)
                self._last_stream_send = now
            else:
                self._last_stream_send = None
            self._stop.wait(1.0 / (self.config.setpoint_rate_hz * self.config.time_scale))

    def take_stream_gap(self) -> float:
        """The longest interval between two streamed setpoints since the last call, vehicle seconds.

        A gap longer than the autopilot's offboard-loss timeout (PX4's COM_OF_LOSS_T) is what
        sends it into its failsafe: the onboard loop reads this to tell that apart from a mode
        change somebody else made.
        """
        gap, self._stream_gap_max = self._stream_gap_max, 0.0
        last = self._last_stream_send
        if last is not None:  # a gap still open (the stream thread not yet back) counts too
            gap = max(gap, time.monotonic() - last)
        return gap * self.config.time_scale

    def _fresh_setpoint(self, now: float) -> VelocitySetpoint:
        """The setpoint to stream: the caller's, or a hover once it is older than ``setpoint_max_age_s``."""
        sp, age = self._setpoint, self.config.setpoint_max_age_s
        if age is None or (now - self._setpoint_wall) * self.config.time_scale <= age:
            self._stale = False
            return sp
        if not self._stale and (any(sp.velocity) or sp.yaw_rate):
            self._stale = True
            self.stale_setpoints += 1
            log.info("setpoint not renewed for %.2f s: streaming a hover until the next one", age)
        return VelocitySetpoint(velocity=(0.0, 0.0, 0.0), yaw_rate=0.0)


def _cmd_name(command: int) -> str:
    return mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)


def _result_name(result: int) -> str:
    return mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else str(result)
