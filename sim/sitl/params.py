"""The SITL vehicle's parameters: a minimal PX4-named set for ground stations' first connection.

The MAVLink Parameter Protocol (mavlink.io/en/services/parameter.html): PARAM_REQUEST_LIST
is answered by every parameter as PARAM_VALUE (each with ``param_count`` and its
``param_index``, so a ground station can re-request missing indices); PARAM_REQUEST_READ
by name (``param_index`` -1) or by index; PARAM_SET by the parameter's new PARAM_VALUE, or,
when the value is refused (read-only, out of range, not finite), by its unchanged value,
which is how the protocol signals a rejected write. Integer parameters travel
bytewise-encoded in the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), as PX4
sends them.

The ArduPilot profile serves ArduCopter names instead (SYSID_THISMAV, FRAME_CLASS,
GUID_TIMEOUT, ...) with C-cast encoding (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST: the
integer's value as a float), as ArduPilot does.

Tuning parameters map onto :class:`sim.sitl.autopilot.AutopilotParams` fields (a write
changes the flight behaviour); the rest are the identity and configuration values
QGroundControl and MAVSDK read on connect (airframe, system id, RC-less operation, battery).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from typing import Any

from sim.sitl.autopilot import Autopilot
from sim.sitl.link import MAV

REAL32 = MAV.MAV_PARAM_TYPE_REAL32
INT32 = MAV.MAV_PARAM_TYPE_INT32

#: PX4 parameter -> AutopilotParams field (REAL32, writable).
TUNING: dict[str, str] = {
    "COM_OF_LOSS_T": "offboard_loss_s",
    "COM_OBL_LAND_T": "failsafe_land_s",
    "MIS_TAKEOFF_ALT": "takeoff_alt",
    "MPC_TKO_SPEED": "takeoff_speed",
    "MPC_LAND_SPEED": "land_speed",
    "COM_DISARM_LAND": "disarm_land_s",
    "COM_DISARM_PRFLT": "disarm_preflight_s",
    "MPC_XY_CRUISE": "rtl_speed",
    "NAV_ACC_RAD": "rtl_accept_radius",
}


@dataclass(frozen=True)
class Static:
    """A configuration parameter: type, value, and whether a PARAM_SET may change it."""

    type: int
    value: float
    writable: bool = True


#: ArduCopter parameter -> AutopilotParams field (REAL32, writable).
TUNING_ARDUPILOT: dict[str, str] = {
    "GUID_TIMEOUT": "guided_timeout_s",
    "DISARM_DELAY": "disarm_preflight_s",
}


def _ardupilot_statics(sysid: int, cells: int, capacity_mah: float) -> dict[str, Static]:
    return {
        "SYSID_THISMAV": Static(INT32, sysid, writable=False),
        "FRAME_CLASS": Static(INT32, 1, writable=False),  # quad
        "FRAME_TYPE": Static(INT32, 1, writable=False),  # X
        "ARMING_CHECK": Static(INT32, 1),
        "EK3_SRC1_POSXY": Static(INT32, 6),  # ExternalNav: the companion's vision pose
        "EK3_SRC1_POSZ": Static(INT32, 1),
        "EK3_SRC1_YAW": Static(INT32, 6),
        "BATT_CAPACITY": Static(INT32, int(capacity_mah)),
        "BATT_LOW_VOLT": Static(REAL32, 3.5 * cells),
        "RTL_ALT": Static(INT32, 0),  # cm; 0: return at the current altitude
    }


def _statics(sysid: int, cells: int, capacity_mah: float) -> dict[str, Static]:
    return {
        "SYS_AUTOSTART": Static(INT32, 4001, writable=False),  # generic quadcopter airframe
        "SYS_AUTOCONFIG": Static(INT32, 0),
        "SYS_HITL": Static(INT32, 0, writable=False),
        "MAV_SYS_ID": Static(INT32, sysid, writable=False),
        "MAV_COMP_ID": Static(INT32, 1, writable=False),
        "MAV_TYPE": Static(INT32, MAV.MAV_TYPE_QUADROTOR, writable=False),
        "COM_RC_IN_MODE": Static(INT32, 4),  # stick input disabled: flown without RC
        "NAV_DLL_ACT": Static(INT32, 0),
        "NAV_RCL_ACT": Static(INT32, 2),
        "COM_OBL_RC_ACT": Static(INT32, 0),
        "CAL_ACC0_ID": Static(INT32, 1310988, writable=False),
        "CAL_GYRO0_ID": Static(INT32, 1310988, writable=False),
        "CAL_MAG0_ID": Static(INT32, 0, writable=False),  # indoors: no magnetometer
        "BAT1_N_CELLS": Static(INT32, cells),
        "BAT1_CAPACITY": Static(REAL32, capacity_mah),
        "RTL_RETURN_ALT": Static(REAL32, 0.0),  # indoors: return at the current altitude
        "RTL_DESCEND_ALT": Static(REAL32, 0.0),
    }


def encode(value: float, ptype: int, bytewise: bool = True) -> float:
    """The PARAM_VALUE float field for ``value`` of type ``ptype`` (integers bytewise or C-cast)."""
    if ptype == INT32 and bytewise:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(field: float, ptype: int, bytewise: bool = True) -> float:
    """The value carried in a PARAM_SET / PARAM_VALUE float field of type ``ptype``."""
    if bytewise and ptype in (INT32, MAV.MAV_PARAM_TYPE_UINT32, MAV.MAV_PARAM_TYPE_INT16, MAV.MAV_PARAM_TYPE_INT8):
        return float(struct.unpack("<i", struct.pack("<f", field))[0])
    return float(field)


class ParamTable:
    """The parameter set of one vehicle, served over a pymavlink codec.

    Args:
        autopilot: whose :class:`AutopilotParams` the tuning parameters read and write.
        mav: the vehicle's pymavlink ``MAVLink``.
        sysid: the vehicle's system id (MAV_SYS_ID).
        cells, capacity_mah: the battery (BAT1_N_CELLS, BAT1_CAPACITY).
        firmware: ``"px4"`` (PX4 names, bytewise) or ``"ardupilot"`` (ArduCopter names, C-cast).
    """

    def __init__(
        self,
        autopilot: Autopilot,
        mav: Any,
        sysid: int,
        cells: int = 6,
        capacity_mah: float = 1e4,
        firmware: str = "px4",
    ) -> None:
        self.autopilot = autopilot
        self.mav = mav
        self.bytewise = firmware != "ardupilot"
        self.tuning = TUNING if self.bytewise else TUNING_ARDUPILOT
        self.statics = (_statics if self.bytewise else _ardupilot_statics)(sysid, cells, capacity_mah)
        self.names: list[str] = [*self.tuning, *self.statics]
        self.warnings: list[str] = []

    def value(self, name: str) -> tuple[float, int]:
        """``(value, MAV_PARAM_TYPE)`` of a parameter.

        Raises:
            KeyError: an unknown name.
        """
        if name in self.tuning:
            return float(getattr(self.autopilot.params, self.tuning[name])), REAL32
        s = self.statics[name]
        return s.value, s.type

    def send(self, name: str) -> None:
        value, ptype = self.value(name)
        field = encode(value, ptype, self.bytewise)
        self.mav.param_value_send(name.encode(), field, ptype, len(self.names), self.names.index(name))

    def handle(self, m: Any) -> bool:
        """Act on PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET; False for anything else."""
        kind = m.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self.names:
                self.send(name)
        elif kind == "PARAM_REQUEST_READ":
            idx = int(m.param_index)
            name = m.param_id if idx < 0 else (self.names[idx] if idx < len(self.names) else "")
            if name in self.names:
                self.send(name)
        elif kind == "PARAM_SET":
            if m.param_id in self.names:
                self.set(m.param_id, decode(float(m.param_value), int(m.param_type), self.bytewise))
                self.send(m.param_id)
        else:
            return False
        return True

    def set(self, name: str, value: float) -> bool:
        """Write a parameter; False (and a warning in :attr:`warnings`) when refused."""
        if not math.isfinite(value):
            return self._refuse(f"{name}: value must be finite")
        if name in self.tuning:
            try:
                self.autopilot.params = replace(self.autopilot.params, **{self.tuning[name]: value})
            except ValueError as exc:
                return self._refuse(str(exc))
            return True
        s = self.statics[name]
        if not s.writable:
            return self._refuse(f"{name} is read-only")
        self.statics[name] = replace(s, value=float(int(value)) if s.type == INT32 else value)
        return True

    def _refuse(self, text: str) -> bool:
        self.warnings.append(text)
        return False
