"""MAVLink at the ground: vehicles' telemetry on UDP and hold/land/RTL commands to one or all.

This is a second, independent path to the airframes beside the companion-computer link:
if an onboard agent hangs, the operator can still land the vehicle through its autopilot.
The station binds one UDP socket (the usual GCS port 14550 by default) and keeps a parser
per sender address, so several vehicles can share the port; each vehicle's system id is
mapped to the address it last sent from, and commands go back there.

MAVLink 2 signing: with a secret key, every outgoing message is signed, and incoming
messages whose signature does not verify (or that are unsigned, unless explicitly allowed)
are dropped and counted in :attr:`GroundStation.rejected`.

Positions are converted from LOCAL_NED to the world ENU frame by :mod:`coopsar.frames`.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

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


def signing_key(secret: str) -> bytes:
    """A 32-byte MAVLink signing key: 64 hex digits as given, anything else hashed with SHA-256."""
    s = secret.strip()
    if len(s) == 64:
        with contextlib.suppress(ValueError):
            return bytes.fromhex(s)
    if not s:
        raise ValueError("empty MAVLink signing secret")
    return hashlib.sha256(s.encode()).digest()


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
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 14550,
        key: bytes | None = None,
        allow_unsigned: bool = False,
        source_system: int = 255,
        on_update: Callable[[Vehicle], None] | None = None,
    ) -> None:
        if key is not None and len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.host = host
        self.key = key
        self.allow_unsigned = allow_unsigned
        self.source_system = source_system
        self.on_update = on_update
        self.vehicles: dict[int, Vehicle] = {}
        self.rejected = 0
        self.received = 0
        self._parsers: dict[tuple[str, int], mavlink.MAVLink] = {}
        self._wire = _Wire()
        self._tx = self._make_mav(self._wire, sign=True)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.settimeout(0.2)
        self.port: int = self._sock.getsockname()[1]
        self._thread: threading.Thread | None = None

    def _make_mav(self, file: object, sign: bool) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(file, srcSystem=self.source_system, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        if self.key is not None:
            mav.signing.secret_key = self.key
            mav.signing.link_id = 0
            mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
            mav.signing.sign_outgoing = sign
            if self.allow_unsigned:
                mav.signing.allow_unsigned_callback = lambda _m, _id: True
        return mav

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
        """Parse one datagram from ``addr`` (the receive thread calls this)."""
        parser = self._parsers.get(addr)
        if parser is None:
            parser = self._parsers[addr] = self._make_mav(None, sign=False)
            parser.robust_parsing = True
        out: list[object] = []
        chunk: bytes = data
        for _ in range(len(data) + 1):
            try:
                msg = parser.parse_char(chunk)
            except mavlink.MAVError as exc:
                self.rejected += 1
                log.debug("dropped MAVLink from %s: %s", addr, exc)
                chunk = b""
                continue
            chunk = b""
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":  # robust parsing reports bad CRCs and signatures this way
                self.rejected += 1
                continue
            out.append(msg)
            self._handle(msg, addr)
        return out

    def _handle(self, msg: object, addr: tuple[str, int]) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()  # type: ignore[attr-defined]
        now = time.time()
        kind = msg.get_type()  # type: ignore[attr-defined]
        with self._lock:
            v = self.vehicles.get(sysid)
            if v is None:
                if kind != "HEARTBEAT":
                    return
                v = self.vehicles[sysid] = Vehicle(sysid, compid, addr, now, now)
            v.address, v.last_seen = addr, now
            v.messages += 1
            self.received += 1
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
        if self.on_update is not None:
            try:
                self.on_update(v)
            except Exception:
                log.exception("MAVLink update callback failed")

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
