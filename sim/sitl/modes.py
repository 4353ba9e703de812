"""PX4 flight modes as MAVLink carries them (HEARTBEAT ``custom_mode``).

PX4 packs its mode into ``custom_mode`` as ``main_mode << 16 | sub_mode << 24`` (see PX4's
``px4_custom_mode.h``); pymavlink's ``mavutil`` decodes it with the same table, so a
standard GCS shows the right mode name.
"""

from __future__ import annotations

from enum import Enum

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class Mode(Enum):
    """The modes this vehicle flies. ``value`` is PX4's ``(main, sub)`` pair."""

    POSCTL = (MAIN_POSCTL, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` of a main/sub mode pair."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    """``(main, sub)`` of a PX4 ``custom_mode``."""
    return (int(value) >> 16) & 0xFF, (int(value) >> 24) & 0xFF


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """The :class:`Mode` a PX4 main/sub pair asks for (``None``: not flown by this vehicle).

    Manual-piloted modes (MANUAL, ALTCTL, STABILIZED, ACRO) need an RC link this vehicle
    does not have and are refused, as PX4 refuses them without RC. AUTO without a sub
    mode means LOITER.
    """
    if main == MAIN_OFFBOARD:
        return Mode.OFFBOARD
    if main == MAIN_POSCTL:
        return Mode.POSCTL
    if main == MAIN_AUTO:
        return {
            SUB_AUTO_LOITER: Mode.HOLD,
            SUB_AUTO_TAKEOFF: Mode.TAKEOFF,
            SUB_AUTO_LAND: Mode.LAND,
            SUB_AUTO_RTL: Mode.RTL,
            0: Mode.HOLD,
        }.get(sub)
    return None


#: ArduCopter flight modes (HEARTBEAT ``custom_mode`` numbers, ArduCopter's ``mode.h`` /
#: the FLTMODE parameter documentation) that the ArduPilot profile flies.
ARDU_STABILIZE = 0
ARDU_GUIDED = 4
ARDU_LOITER = 5
ARDU_RTL = 6
ARDU_LAND = 9
ARDU_BRAKE = 17

#: ArduCopter custom mode -> the :class:`Mode` flying it (GUIDED is the offboard mode).
ARDU_TO_MODE: dict[int, Mode] = {
    ARDU_GUIDED: Mode.OFFBOARD,
    ARDU_LOITER: Mode.HOLD,
    ARDU_BRAKE: Mode.HOLD,
    ARDU_RTL: Mode.RTL,
    ARDU_LAND: Mode.LAND,
}


def ardu_custom_mode(mode: Mode, hold: int = ARDU_LOITER) -> int:
    """The ArduCopter ``custom_mode`` a :class:`Mode` reports (a guided take-off is GUIDED).

    Args:
        hold: which hold mode was asked for (LOITER or BRAKE), reported for :attr:`Mode.HOLD`.
    """
    return {
        Mode.OFFBOARD: ARDU_GUIDED,
        Mode.TAKEOFF: ARDU_GUIDED,
        Mode.HOLD: hold,
        Mode.POSCTL: ARDU_LOITER,
        Mode.RTL: ARDU_RTL,
        Mode.LAND: ARDU_LAND,
    }[mode]
