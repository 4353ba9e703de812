"""The MAVLink mission protocol, vehicle side, for all three mission types.

Follows the MAVLink Mission Protocol (mavlink.io/en/services/mission.html):

* Upload: the ground sends MISSION_COUNT(count, mission_type); the vehicle requests every
  item in order with MISSION_REQUEST_INT(seq, mission_type), re-requesting on a timeout or
  an out-of-order item, and ends the transfer with MISSION_ACK(mission_type): ACCEPTED, or
  the error that refused the plan (NO_SPACE, UNSUPPORTED, UNSUPPORTED_FRAME,
  INVALID_PARAM5_X/6_Y, OPERATION_CANCELLED after the retries). A count of 0 clears that
  plan. A refused upload leaves the stored plan as it was.
* Download: MISSION_REQUEST_LIST(mission_type) is answered by MISSION_COUNT(mission_type),
  each MISSION_REQUEST_INT / MISSION_REQUEST by MISSION_ITEM_INT; a sequence number past
  the end gets MISSION_ACK(INVALID_SEQUENCE).
* MISSION_CLEAR_ALL(mission_type, or MAV_MISSION_TYPE_ALL) clears and acks.

Every reply echoes the request's ``mission_type`` (MISSION, FENCE or RALLY). Which
commands each type takes follows PX4's ``mavlink_mission.cpp``: the mission takes
navigation and DO commands, the fence its NAV_FENCE_* items, rally NAV_RALLY_POINT; frames
are the global ones and MAV_FRAME_MISSION. The vehicle stores plans (so a ground station's
round trip works); it does not fly AUTO.MISSION.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from sim.sitl.link import MAV

MAX_ITEMS = 500
RETRY_S = 0.5
RETRIES = 5

TYPES = (MAV.MAV_MISSION_TYPE_MISSION, MAV.MAV_MISSION_TYPE_FENCE, MAV.MAV_MISSION_TYPE_RALLY)
GLOBAL_FRAMES = {
    MAV.MAV_FRAME_GLOBAL,
    MAV.MAV_FRAME_GLOBAL_INT,
    MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_MISSION_COMMANDS = {
    MAV.MAV_CMD_NAV_WAYPOINT,
    MAV.MAV_CMD_NAV_LOITER_UNLIM,
    MAV.MAV_CMD_NAV_LOITER_TIME,
    MAV.MAV_CMD_NAV_LOITER_TURNS,
    MAV.MAV_CMD_NAV_LOITER_TO_ALT,
    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV.MAV_CMD_NAV_LAND,
    MAV.MAV_CMD_NAV_TAKEOFF,
    MAV.MAV_CMD_NAV_DELAY,
    MAV.MAV_CMD_CONDITION_DELAY,
    MAV.MAV_CMD_DO_JUMP,
    MAV.MAV_CMD_DO_CHANGE_SPEED,
    MAV.MAV_CMD_DO_SET_HOME,
    MAV.MAV_CMD_DO_SET_ROI_LOCATION,
    MAV.MAV_CMD_DO_SET_ROI_NONE,
    MAV.MAV_CMD_DO_SET_SERVO,
    MAV.MAV_CMD_DO_DIGICAM_CONTROL,
    MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    MAV.MAV_CMD_DO_MOUNT_CONTROL,
    MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    MAV.MAV_CMD_IMAGE_START_CAPTURE,
    MAV.MAV_CMD_IMAGE_STOP_CAPTURE,
    MAV.MAV_CMD_VIDEO_START_CAPTURE,
    MAV.MAV_CMD_VIDEO_STOP_CAPTURE,
}
COMMANDS: dict[int, set[int]] = {
    MAV.MAV_MISSION_TYPE_MISSION: _MISSION_COMMANDS,
    MAV.MAV_MISSION_TYPE_FENCE: {
        MAV.MAV_CMD_NAV_FENCE_RETURN_POINT,
        MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        MAV.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        MAV.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    },
    MAV.MAV_MISSION_TYPE_RALLY: {MAV.MAV_CMD_NAV_RALLY_POINT},
}
#: Mission commands without a position (their x, y are parameters, any frame is fine).
_NO_POSITION = {
    MAV.MAV_CMD_NAV_DELAY,
    MAV.MAV_CMD_CONDITION_DELAY,
    MAV.MAV_CMD_DO_JUMP,
    MAV.MAV_CMD_DO_CHANGE_SPEED,
    MAV.MAV_CMD_DO_SET_ROI_NONE,
    MAV.MAV_CMD_DO_SET_SERVO,
    MAV.MAV_CMD_DO_DIGICAM_CONTROL,
    MAV.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    MAV.MAV_CMD_DO_MOUNT_CONTROL,
    MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    MAV.MAV_CMD_IMAGE_START_CAPTURE,
    MAV.MAV_CMD_IMAGE_STOP_CAPTURE,
    MAV.MAV_CMD_VIDEO_START_CAPTURE,
    MAV.MAV_CMD_VIDEO_STOP_CAPTURE,
    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH,
}


@dataclass(frozen=True)
class MissionItem:
    """One stored plan item, as MISSION_ITEM_INT carries it (x, y: degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, m: Any) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees, scaled to degE7)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = 1e7 if m.frame in GLOBAL_FRAMES else 1e4  # local x, y: the protocol's 1e4 scaling
            x, y = round(float(x) * scale), round(float(y) * scale)
        return cls(
            int(m.seq),
            int(m.frame),
            int(m.command),
            int(m.current),
            int(m.autocontinue),
            (float(m.param1), float(m.param2), float(m.param3), float(m.param4)),
            int(x),
            int(y),
            float(m.z),
        )


def check_item(item: MissionItem, mission_type: int) -> int:
    """``MAV_MISSION_ACCEPTED`` or the MAV_MISSION_RESULT refusing ``item`` in a plan of that type."""
    if item.command not in COMMANDS[mission_type]:
        return MAV.MAV_MISSION_UNSUPPORTED
    positional = item.command not in _NO_POSITION
    if positional and item.frame not in GLOBAL_FRAMES:
        return MAV.MAV_MISSION_UNSUPPORTED_FRAME
    if not positional and item.frame not in (MAV.MAV_FRAME_MISSION, *GLOBAL_FRAMES):
        return MAV.MAV_MISSION_UNSUPPORTED_FRAME
    if positional and not abs(item.x) <= 900_000_000:
        return MAV.MAV_MISSION_INVALID_PARAM5_X
    if positional and not abs(item.y) <= 1_800_000_000:
        return MAV.MAV_MISSION_INVALID_PARAM6_Y
    return MAV.MAV_MISSION_ACCEPTED


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    requested_at: float = 0.0
    retries: int = 0


class MissionServer:
    """Stores the three plans and runs the protocol over a pymavlink codec.

    Args:
        mav: the vehicle's pymavlink ``MAVLink`` (replies go to every peer, addressed to
            the requester's system and component).
        clock: wall clock for the re-request timer.

    Attributes:
        plans: the stored plan of each mission type.
    """

    def __init__(self, mav: Any, clock: Any = time.monotonic) -> None:
        self.mav = mav
        self.clock = clock
        self.plans: dict[int, list[MissionItem]] = {t: [] for t in TYPES}
        self._upload: _Upload | None = None

    def handle(self, m: Any) -> bool:
        """Act on one mission-protocol message; False if ``m`` is not one."""
        kind = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        mtype = int(getattr(m, "mission_type", 0))
        if kind == "MISSION_COUNT":
            self._count(src, mtype, int(m.count))
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(src, mtype, m)
        elif kind == "MISSION_REQUEST_LIST":
            if self._type_ok(src, mtype):
                self.mav.mission_count_send(*src, len(self.plans[mtype]), mtype)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(src, mtype, int(m.seq))
        elif kind == "MISSION_CLEAR_ALL":
            types = TYPES if mtype == MAV.MAV_MISSION_TYPE_ALL else (mtype,)
            if mtype != MAV.MAV_MISSION_TYPE_ALL and not self._type_ok(src, mtype):
                return True
            for t in types:
                self.plans[t] = []
            self.mav.mission_ack_send(*src, MAV.MAV_MISSION_ACCEPTED, mtype)
        elif kind == "MISSION_ACK":
            pass  # the end of a download: nothing to do
        else:
            return False
        return True

    def tick(self) -> None:
        """Re-request an overdue upload item; cancel the upload after :data:`RETRIES`."""
        up = self._upload
        if up is None or self.clock() - up.requested_at < RETRY_S:
            return
        if up.retries >= RETRIES:
            self._upload = None
            self.mav.mission_ack_send(*up.partner, MAV.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        self._request(up)

    # ---------------------------------------------------------------- internals
    def _type_ok(self, src: tuple[int, int], mtype: int) -> bool:
        if mtype in TYPES:
            return True
        self.mav.mission_ack_send(*src, MAV.MAV_MISSION_UNSUPPORTED, mtype)
        return False

    def _count(self, src: tuple[int, int], mtype: int, count: int) -> None:
        if not self._type_ok(src, mtype):
            return
        if count > MAX_ITEMS:
            self.mav.mission_ack_send(*src, MAV.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._upload = None
            self.plans[mtype] = []
            self.mav.mission_ack_send(*src, MAV.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = _Upload(src, mtype, count)
        self._request(self._upload)

    def _request(self, up: _Upload) -> None:
        up.requested_at = self.clock()
        self.mav.mission_request_int_send(*up.partner, len(up.items), up.mission_type)

    def _item(self, src: tuple[int, int], mtype: int, m: Any) -> None:
        up = self._upload
        if up is None or src != up.partner or mtype != up.mission_type:
            return  # a late duplicate, or someone else's transfer
        item = MissionItem.from_message(m)
        if item.seq != len(up.items):
            if item.seq > len(up.items):
                self._request(up)  # out of order: ask again for the one we need
            return
        result = check_item(item, mtype)
        if result != MAV.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.mav.mission_ack_send(*src, result, mtype)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request(up)
            return
        self.plans[mtype] = up.items
        self._upload = None
        self.mav.mission_ack_send(*src, MAV.MAV_MISSION_ACCEPTED, mtype)

    def _send_item(self, src: tuple[int, int], mtype: int, seq: int) -> None:
        if not self._type_ok(src, mtype):
            return
        plan = self.plans[mtype]
        if not 0 <= seq < len(plan):
            self.mav.mission_ack_send(*src, MAV.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = plan[seq]
        self.mav.mission_item_int_send(
            *src, it.seq, it.frame, it.command, it.current, it.autocontinue, *it.params, it.x, it.y, it.z, mtype
        )
