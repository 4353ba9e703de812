"""MAVLink at the ground: vehicles' telemetry on UDP and hold/land/RTL commands to one or all.

This is a second, independent path to the airframes beside the companion-computer link:
if an onboard agent hangs, the operator can still land the vehicle through its autopilot.
The station binds one UDP socket (the usual GCS port 14550 by default); several vehicles
share it. Each vehicle's system id is mapped to the address its autopilot last sent from,
and commands go back there.

MAVLink 2 signing (:mod:`coopsar.mavsign`): with a key, every outgoing message is signed,
and one parser checks every incoming datagram whatever its address, so replay protection
is per stream (link id, system, component), not per UDP port: a signed packet replayed
from another port is refused. A frame with a bad signature is always dropped, also with
``allow_unsigned`` (which admits only frames carrying no signature), and cannot move a
stream's timestamp.

Who may change a vehicle: the first heartbeat of a system from a component that names an
autopilot (not ``MAV_AUTOPILOT_INVALID``, not a GCS) creates the vehicle and pins that
component; afterwards only that component's messages change the vehicle's state, and only
an *authenticated* one (signed with the key; any message when signing is off) moves its
address. Unsigned frames admitted by ``allow_unsigned`` update state only from the
vehicle's current address.

Every refused frame is counted in :attr:`GroundStation.rejected` and reported through
``on_reject`` (the server turns it into a ``mavlink_rejected`` event), at most one report
per reason and source address per second, carrying how many frames it stands for.

Positions are converted from LOCAL_NED to the world ENU frame by :mod:`coopsar.frames`.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

from coopsar import mavsign
from coopsar.frames import ned_to_enu, yaw_ned_to_enu

log = logging.getLogger(__name__)

GroundCommand = Literal["hold", "land", "rtl"]

_PX4 = mavlink.MAV_AUTOPILOT_PX4
_ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
_PX4_AUTO, _PX4_LOITER = 4, 3
_ARDU_BRAKE = 17
_LANDED = {
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}


signing_key = mavsign.signing_key
"""A 32-byte key from a secret (kept here for existing importers; see :mod:`coopsar.mavsign`)."""

REPORT_INTERVAL_S = 1.0
"""At most one rejection report per reason and source address in this interval."""


@dataclass(frozen=True)
class MavlinkRejection:
    """A refused incoming frame (or several of one kind, ``count``), for the operator's events."""

    reason: str
    address: str
    sysid: int | None
    compid: int | None
    count: int = 1


@dataclass
class Vehicle:
    """What the ground station knows of one vehicle (by MAVLink system id)."""

    sysid: int
    compid: int
    address: tuple[str, int]
    first_seen: float
    last_seen: float
    autopilot: int = 0
    vehicle_type: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    position: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None
    yaw: float | None = None
    battery: float | None = None
    landed: str = "unknown"
    messages: int = 0
    acks: dict[int, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["address"] = f"{self.address[0]}:{self.address[1]}"
        d["acks"] = {
            mavlink.enums["MAV_CMD"][k].name if k in mavlink.enums["MAV_CMD"] else str(k): v
            for k, v in self.acks.items()
        }
        return d


class _Wire:
    """File-like sink that pymavlink's encoder writes packed messages into."""

    def __init__(self) -> None:
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf += data


class GroundStation:
    """UDP MAVLink endpoint of the ground station.

    Args:
        host: bind address (``0.0.0.0`` to hear vehicles on a LAN).
        port: UDP port; 0 lets the OS pick (tests), read back from :attr:`port`.
        key: MAVLink 2 signing key (32 bytes) or None for unsigned operation.
        allow_unsigned: with a key, still accept unsigned incoming messages.
        source_system: our system id (255 is the GCS convention).
        on_update: called from the receive thread with each vehicle after a message.
        on_reject: called from the receive thread with refused frames (rate-limited).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 14550,
        key: bytes | None = None,
        allow_unsigned: bool = False,
        source_system: int = 255,
        on_update: Callable[[Vehicle], None] | None = None,
        on_reject: Callable[[MavlinkRejection], None] | None = None,
    ) -> None:
        if key is not None and len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.host = host
        self.key = key
        self.allow_unsigned = allow_unsigned
        self.source_system = source_system
        self.on_update = on_update
        self.on_reject = on_reject
        self.vehicles: dict[int, Vehicle] = {}
        self.rejected = 0
        self.received = 0
        self.ignored = 0
        self._reports: dict[tuple[str, str], tuple[float, int]] = {}
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self._verifier = mavsign.install(self._rx, key, allow_unsigned) if key is not None else None
        self._wire = _Wire()
        self._tx = mavlink.MAVLink(
            self._wire, srcSystem=self.source_system, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER
        )
        if key is not None:
            mavsign.install(self._tx, key)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.settimeout(0.2)
        self.port: int = self._sock.getsockname()[1]
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GroundStation:
        """Start the receive thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="mavlink-ground", daemon=True)
            self._thread.start()
            log.info(
                "MAVLink ground station on udp %s:%d (signing %s)", self.host, self.port, "on" if self.key else "off"
            )
        return self

    def stop(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> GroundStation:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ receive
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.feed(data, addr)

    def feed(self, data: bytes, addr: tuple[str, int]) -> list[object]:
        """Parse one datagram from ``addr`` (the receive thread calls this); returns accepted messages.

        A datagram carries whole frames, so the parser starts afresh for each: a truncated
        tail never swallows the start of the next datagram (which may come from elsewhere).
        """
        rx = self._rx
        rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False
        out: list[object] = []
        if self._verifier is not None:
            self._verifier.begin_frame()
        chunk: bytes = data
        while True:  # frame by frame, so each refusal is reported with its own reason
            try:
                msg = rx.parse_char(chunk)
            except mavlink.MAVError as exc:
                self._reject(f"unparsable: {exc}", addr, None, None)
                return out
            chunk = b""
            if msg is None:
                if rx.buf_len() > 0:
                    self._reject(f"truncated frame ({rx.buf_len()} bytes left over)", addr, None, None)
                return out
            if msg.get_type() == "BAD_DATA":  # robust parsing reports bad CRCs and signatures this way
                self._bad_data(msg, addr)
            elif self._handle(msg, addr):
                out.append(msg)
            if self._verifier is not None:
                self._verifier.begin_frame()

    def _bad_data(self, msg: object, addr: tuple[str, int]) -> None:
        raw = bytes(msg.data)  # type: ignore[attr-defined]
        sysid = compid = None
        if len(raw) >= 7 and raw[0] == mavlink.PROTOCOL_MARKER_V2:
            sysid, compid = raw[5], raw[6]
        elif len(raw) >= 5 and raw[0] == mavlink.PROTOCOL_MARKER_V1:
            sysid, compid = raw[3], raw[4]
        reason = str(msg.reason)  # type: ignore[attr-defined]
        rejection = self._verifier.last_rejection if self._verifier is not None else None
        if reason == "Invalid signature" and rejection is not None:
            reason = rejection.reason
        self._reject(reason, addr, sysid, compid)

    def _reject(self, reason: str, addr: tuple[str, int], sysid: int | None, compid: int | None) -> None:
        """Count a refused frame and report it, coalesced per reason and address per second."""
        self.rejected += 1
        where = f"{addr[0]}:{addr[1]}"
        log.debug("dropped MAVLink from %s (system %s): %s", where, sysid, reason)
        now = time.monotonic()
        key = (reason[:24], where)  # the reason's kind, without its varying numbers
        last, pending = self._reports.get(key, (-REPORT_INTERVAL_S, 0))
        pending += 1
        if now - last < REPORT_INTERVAL_S:
            self._reports[key] = (last, pending)
            return
        if len(self._reports) > 1024:  # many spoofed addresses: forget old entries
            self._reports.clear()
        self._reports[key] = (now, 0)
        if self.on_reject is not None:
            try:
                self.on_reject(MavlinkRejection(reason, where, sysid, compid, pending))
            except Exception:
                log.exception("MAVLink rejection callback failed")

    def _accept_source(self, msg: object, addr: tuple[str, int]) -> Vehicle | str:
        """The vehicle this message may change, or why it may not (see the module docstring)."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()  # type: ignore[attr-defined]
        authenticated = self.key is None or msg.get_signed()  # type: ignore[attr-defined]
        v = self.vehicles.get(sysid)
        if v is None:
            if msg.get_type() != "HEARTBEAT":  # type: ignore[attr-defined]
                return "ignore"
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavlink.MAV_TYPE_GCS:  # type: ignore[attr-defined]
                return "ignore"
            v = self.vehicles[sysid] = Vehicle(sysid, compid, addr, time.time(), time.time())
            return v
        if compid != v.compid:
            return "ignore"
        if addr != v.address and not authenticated:
            return f"unsigned frame for system {sysid} from {addr[0]}:{addr[1]}, not its address"
        return v

    def _handle(self, msg: object, addr: tuple[str, int]) -> bool:
        """Apply one accepted frame; False if it was ignored or refused."""
        now = time.time()
        kind = msg.get_type()  # type: ignore[attr-defined]
        with self._lock:
            v = self._accept_source(msg, addr)
            if isinstance(v, str):
                refused = v
            else:
                refused = ""
                v.address, v.last_seen = addr, now
                v.messages += 1
                self.received += 1
                self._apply(v, kind, msg)
        if refused == "ignore":
            self.ignored += 1
            return False
        if refused:
            self._reject(refused, addr, msg.get_srcSystem(), msg.get_srcComponent())  # type: ignore[attr-defined]
            return False
        if self.on_update is not None:
            try:
                self.on_update(v)  # type: ignore[arg-type]
            except Exception:
                log.exception("MAVLink update callback failed")
        return True

    @staticmethod
    def _apply(v: Vehicle, kind: str, msg: object) -> None:
        if kind == "HEARTBEAT":
            v.autopilot, v.vehicle_type = msg.autopilot, msg.type  # type: ignore[attr-defined]
            v.base_mode, v.custom_mode = msg.base_mode, msg.custom_mode  # type: ignore[attr-defined]
            v.system_status = msg.system_status  # type: ignore[attr-defined]
            v.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]
        elif kind == "LOCAL_POSITION_NED":
            p = ned_to_enu([msg.x, msg.y, msg.z])  # type: ignore[attr-defined]
            w = ned_to_enu([msg.vx, msg.vy, msg.vz])  # type: ignore[attr-defined]
            v.position = (float(p[0]), float(p[1]), float(p[2]))
            v.velocity = (float(w[0]), float(w[1]), float(w[2]))
        elif kind == "ATTITUDE":
            v.yaw = float(yaw_ned_to_enu(msg.yaw))  # type: ignore[attr-defined]
        elif kind in ("SYS_STATUS", "BATTERY_STATUS") and msg.battery_remaining >= 0:  # type: ignore[attr-defined]
            v.battery = msg.battery_remaining / 100.0  # type: ignore[attr-defined]
        elif kind == "EXTENDED_SYS_STATE":
            v.landed = _LANDED.get(msg.landed_state, "unknown")  # type: ignore[attr-defined]
        elif kind == "COMMAND_ACK":
            v.acks[msg.command] = msg.result  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ send
    def snapshot(self) -> list[dict[str, object]]:
        """Every known vehicle, as JSON-ready dicts."""
        with self._lock:
            return [v.to_dict() for v in sorted(self.vehicles.values(), key=lambda v: v.sysid)]

    def _send(self, v: Vehicle, msg: object) -> None:
        with self._lock:
            self._wire.buf = b""
            self._tx.send(msg)
            data = self._wire.buf
        self._sock.sendto(data, v.address)

    def _encode(self, v: Vehicle, command: GroundCommand) -> object:
        tx = self._tx
        if command == "land":
            return tx.command_long_encode(v.sysid, v.compid, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        if command == "rtl":
            return tx.command_long_encode(
                v.sysid, v.compid, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0
            )
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if v.autopilot == _PX4:
            return tx.command_long_encode(
                v.sysid, v.compid, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, _PX4_AUTO, _PX4_LOITER, 0, 0, 0, 0
            )
        if v.autopilot == _ARDUPILOT:
            return tx.command_long_encode(
                v.sysid, v.compid, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, _ARDU_BRAKE, 0, 0, 0, 0, 0
            )
        return tx.command_long_encode(v.sysid, v.compid, mavlink.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 0, 0, 0, 0)

    def command(self, command: GroundCommand, sysid: int | None = None) -> list[int]:
        """Send ``hold``, ``land`` or ``rtl`` to one vehicle (by system id) or to all.

        Hold is the autopilot's own hover mode (PX4 AUTO.LOITER, ArduPilot BRAKE, otherwise
        ``MAV_CMD_NAV_LOITER_UNLIM``); land is ``MAV_CMD_NAV_LAND``; rtl is
        ``MAV_CMD_NAV_RETURN_TO_LAUNCH``. Returns the system ids sent to.

        Raises:
            KeyError: ``sysid`` has never been heard from.
            ValueError: an unknown command.
        """
        if command not in ("hold", "land", "rtl"):
            raise ValueError(f"unknown MAVLink ground command {command!r}; use hold, land or rtl")
        with self._lock:
            if sysid is None:
                targets = list(self.vehicles.values())
            elif sysid in self.vehicles:
                targets = [self.vehicles[sysid]]
            else:
                raise KeyError(f"no MAVLink vehicle with system id {sysid}")
        for v in targets:
            self._send(v, self._encode(v, command))
        return [v.sysid for v in targets]

    def heartbeat(self) -> None:
        """Send a GCS heartbeat to every known vehicle (autopilots expect one for GCS failsafe)."""
        with self._lock:
            targets = list(self.vehicles.values())
        for v in targets:
            self._send(v, self._tx.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
