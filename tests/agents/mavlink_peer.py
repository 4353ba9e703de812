"""A small PX4-like MAVLink vehicle for testing the autopilot client without the simulator.

It is a real MAVLink 2 endpoint over UDP (pymavlink): it sends HEARTBEAT (PX4 custom modes),
LOCAL_POSITION_NED, ATTITUDE and EXTENDED_SYS_STATE, acknowledges COMMAND_LONG (arm/disarm,
set mode, take-off, land), integrates SET_POSITION_TARGET_LOCAL_NED velocities in offboard
mode, and records VISION_POSITION_ESTIMATE. Kinematics only: no dynamics, no geometry.
"""

from __future__ import annotations

import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

OFFBOARD = (6, 0)
HOLD = (4, 3)
LAND = (4, 6)


class MavlinkPeer:
    """A kinematic vehicle sending to ``udpout:127.0.0.1:PORT`` (the client listens there).

    Args:
        port: the client's listening UDP port.
        offboard_timeout_s: setpoint silence after which offboard falls back to hold (vehicle time).
        time_scale: vehicle seconds per wall second (runs faster than real time when > 1).
        sysid: its MAVLink system id.

    Attributes:
        silent: while set, it sends nothing at all (an autopilot whose link went quiet).
        temp_reject: answer this many next commands MAV_RESULT_TEMPORARILY_REJECTED.
        in_progress_s: answer take-off IN_PROGRESS first, then ACCEPTED after this long.
        received: every COMMAND_LONG as ``(wall time, command, target_system)``.
    """

    def __init__(self, port: int, offboard_timeout_s: float = 0.5, time_scale: float = 1.0, sysid: int = 1) -> None:
        self.sysid = sysid
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1)
        self.ned = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.armed = False
        self.mode = HOLD
        self.in_air = False
        self.last_setpoint = 0.0
        self.stream_start = 0.0
        self.setpoints = 0
        self.vision: list[object] = []
        self.commands: list[int] = []
        self.refuse_arm = False
        self.deny_offboard = 0  # refuse this many offboard switches whatever the stream (a stream gap)
        self.silent = False
        self.temp_reject = 0
        self.in_progress_s: float | None = None
        self.received: list[tuple[float, int, int]] = []
        self._pending: list[tuple[float, int]] = []
        self.offboard_timeout_s = offboard_timeout_s / time_scale
        self.time_scale = time_scale
        self.failsafe_events = 0
        self.east_limit: float | None = None  # an invisible wall: east (ENU x) never passes it
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    def _ack(self, command: int, result: int = mavlink.MAV_RESULT_ACCEPTED) -> None:
        if not self.silent:
            self.conn.mav.command_ack_send(command, result)

    def _on(self, msg: object) -> None:
        kind = msg.get_type()
        if getattr(msg, "target_system", self.sysid) not in (0, self.sysid):
            return  # addressed to another vehicle
        if kind == "COMMAND_LONG":
            self.received.append((time.monotonic(), msg.command, msg.target_system))
            self.commands.append(msg.command)
            if self.temp_reject > 0:
                self.temp_reject -= 1
                self._ack(msg.command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            if msg.command == mavlink.MAV_CMD_NAV_TAKEOFF and self.in_progress_s is not None:
                self._ack(msg.command, mavlink.MAV_RESULT_IN_PROGRESS)
                self._pending.append((time.monotonic() + self.in_progress_s, msg.command))
                return
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.refuse_arm and msg.param1 == 1:
                    self._ack(msg.command, mavlink.MAV_RESULT_DENIED)
                    return
                self.armed = msg.param1 == 1
            elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                mode = (int(msg.param2), int(msg.param3))
                # PX4: offboard only after more than a second of unbroken setpoint stream
                now = time.monotonic()
                gap = now - self.last_setpoint > 0.5 / self.time_scale
                young = gap or now - self.stream_start < 1.0 / self.time_scale
                if mode == OFFBOARD and (young or self.deny_offboard > 0):
                    self.deny_offboard = max(0, self.deny_offboard - 1)
                    self._ack(msg.command, mavlink.MAV_RESULT_DENIED)
                    return
                self.mode = mode
            elif msg.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                self.vel = [0.0, 0.0, -1.0]
            self._ack(msg.command)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if time.monotonic() - self.last_setpoint > 0.5 / self.time_scale:
                self.stream_start = time.monotonic()
            self.last_setpoint = time.monotonic()
            self.setpoints += 1
            if self.mode == OFFBOARD and self.armed:
                self.vel = [msg.vx, msg.vy, msg.vz]
                self.yaw_rate = msg.yaw_rate
        elif kind == "VISION_POSITION_ESTIMATE":
            self.vision.append(msg)

    def _run(self) -> None:
        dt = 0.01
        next_tel = 0.0
        while not self._stop.is_set():
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                self._on(msg)
            now = time.monotonic()
            for due, command in [p for p in self._pending if p[0] <= now]:
                self._pending.remove((due, command))
                self._ack(command)
            if self.mode == OFFBOARD and now - self.last_setpoint > self.offboard_timeout_s:
                self.mode = HOLD
                self.failsafe_events += 1
            if self.mode == HOLD:
                self.vel, self.yaw_rate = [0.0, 0.0, 0.0], 0.0
            if self.mode == LAND:
                self.vel, self.yaw_rate = [0.0, 0.0, 0.5], 0.0
            if self.armed:
                for i in range(3):
                    self.ned[i] += self.vel[i] * dt * self.time_scale
                if self.east_limit is not None and self.ned[1] > self.east_limit:
                    self.ned[1] = self.east_limit
                self.yaw += self.yaw_rate * dt * self.time_scale
            if self.ned[2] >= 0.0:
                self.ned[2] = 0.0
                self.in_air = False
                if self.mode == LAND:
                    self.armed = False
            else:
                self.in_air = True
            if now >= next_tel and not self.silent:
                self._telemetry(now)
                next_tel = now + 0.05 / self.time_scale
            time.sleep(dt)

    def _telemetry(self, now: float) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        custom = (self.mode[0] << 16) | (self.mode[1] << 24)
        self.conn.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, mavlink.MAV_STATE_ACTIVE
        )
        ms = int(now * 1000) & 0xFFFFFFFF
        self.conn.mav.local_position_ned_send(ms, *self.ned, *self.vel)
        self.conn.mav.attitude_send(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, self.yaw_rate)
        state = mavlink.MAV_LANDED_STATE_IN_AIR if self.in_air else mavlink.MAV_LANDED_STATE_ON_GROUND
        self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, state)
