"""A PX4-like autopilot state machine over one simulated airframe (no I/O).

It owns what PX4's commander and navigator decide: arming, flight mode, take-off, landing,
position hold, return to launch, the offboard setpoint stream (its entry rule and its loss
failsafe), auto-disarm and the crash state. Each physics tick it turns the active mode into the body-frame velocity
command the :class:`sim.dynamics.Quadrotor` flies. It works on the vehicle's *estimated*
position (as PX4 does on its EKF), so an odometry z drift makes hold and take-off
altitudes drift too, which is the problem the onboard altitude filter solves.

Offboard entry follows PX4 (docs.px4.io, "Offboard Mode"): "PX4 enables offboard control
only after receiving the signal for more than a second"; a setpoint stream counts as present
while no gap exceeds COM_OF_LOSS_T, so the switch is refused (TEMPORARILY_REJECTED, as
PX4's commander answers a mode switch whose requirements are not met yet) until the current
unbroken stream is ``offboard_stream_s`` old.

Return to launch follows PX4's Return mode for multicopters (docs.px4.io, "Return Mode"):
fly home along a route (:mod:`sim.sitl.rtl` plans it: straight where clear, else the
waypoint graph), then descend and land there; the mode stays AUTO.RTL through the landing
and the vehicle auto-disarms after touchdown (COM_DISARM_LAND).

ArduPilot profile (``AutopilotParams.guided``), as ArduCopter's GUIDED mode behaves
(ardupilot.org, "Guided Mode" and "Copter Commands in Guided Mode"): OFFBOARD stands for
GUIDED and needs no setpoint stream to enter; take-off is only by MAV_CMD_NAV_TAKEOFF in
GUIDED (refused in other modes), after which the vehicle holds in GUIDED; velocity
setpoints are ignored on the ground; a velocity setpoint older than ``guided_timeout_s``
(GUID_TIMEOUT) stops the vehicle, holding position, without leaving GUIDED (there is no
offboard-loss mode change).

Frames: world ENU throughout; the MAVLink layer converts NED setpoints before they get here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from sim.sitl.modes import Mode

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class AutopilotParams:
    """Autopilot behaviour, named after the PX4 parameters they mirror.

    Attributes:
        offboard_loss_s: offboard setpoint timeout before the failsafe (COM_OF_LOSS_T;
            0.5 s here as the issue asks).
        failsafe_land_s: after an offboard loss, hold this long, then land.
        takeoff_alt: default take-off height above the take-off point, m (MIS_TAKEOFF_ALT).
        takeoff_speed: climb rate in take-off, m/s (MPC_TKO_SPEED).
        land_speed: descent rate in land, m/s (MPC_LAND_SPEED).
        pos_gain: position-hold proportional gain, 1/s (MPC_XY_P / MPC_Z_P).
        hold_speed_max: largest correction speed of position hold, m/s.
        yaw_gain: yaw-hold proportional gain, 1/s (MC_YAW_P).
        disarm_land_s: disarm this long after landing (COM_DISARM_LAND).
        disarm_preflight_s: disarm when armed this long without taking off (COM_DISARM_PRFLT).
        offboard_stream_s: how long an unbroken setpoint stream must have been present before
            OFFBOARD is accepted (PX4: "more than a second").
        rtl_speed: cruise speed of return to launch, m/s (MPC_XY_CRUISE).
        rtl_accept_radius: a route waypoint counts as reached within this distance, m
            (NAV_ACC_RAD).
        guided: ArduCopter GUIDED semantics instead of PX4 OFFBOARD (see the module docstring).
        guided_timeout_s: ArduCopter's GUID_TIMEOUT: a velocity setpoint this old stops the vehicle.
    """

    offboard_loss_s: float = 0.5
    failsafe_land_s: float = 5.0
    takeoff_alt: float = 1.0
    takeoff_speed: float = 0.5
    land_speed: float = 0.4
    pos_gain: float = 1.0
    hold_speed_max: float = 0.5
    yaw_gain: float = 1.5
    disarm_land_s: float = 2.0
    disarm_preflight_s: float = 10.0
    offboard_stream_s: float = 1.0
    rtl_speed: float = 0.8
    rtl_accept_radius: float = 0.2
    guided: bool = False
    guided_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        positive = ("offboard_loss_s", "takeoff_alt", "takeoff_speed", "land_speed", "pos_gain", "hold_speed_max")
        for name in (*positive, "rtl_speed", "rtl_accept_radius", "guided_timeout_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AutopilotParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("failsafe_land_s", "offboard_stream_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"AutopilotParams.{name} must be >= 0, got {getattr(self, name)}")


class SetpointKind(Enum):
    VELOCITY = "velocity"
    POSITION = "position"


@dataclass(frozen=True)
class Setpoint:
    """One offboard setpoint in the world frame (ENU).

    Attributes:
        kind: velocity or position.
        vector: world velocity (m/s) or position (m).
        yaw_rate: rad/s CCW, or ``None`` to hold yaw.
        yaw: absolute yaw target (rad, CCW from +x), used when ``yaw_rate`` is ``None``.
    """

    kind: SetpointKind
    vector: tuple[float, float, float]
    yaw_rate: float | None = None
    yaw: float | None = None


class CommandResult(Enum):
    """Outcome of a command, mapped to MAV_RESULT by the MAVLink layer."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


#: Plans a return route from an estimated position: waypoints ending over the take-off
#: point, or ``None`` when no clear route exists (see :class:`sim.sitl.rtl.ReturnPlanner`).
RoutePlanner = Callable[[F64], "list[F64] | None"]


class Autopilot:
    """The state machine. Call :meth:`update` every physics tick.

    Args:
        params: behaviour parameters.
        planner: return-to-launch route planner; default: straight to where it armed.
    """

    def __init__(self, params: AutopilotParams | None = None, planner: RoutePlanner | None = None) -> None:
        self.params = params or AutopilotParams()
        self.planner = planner
        self.armed = False
        self.mode = Mode.HOLD
        self.crashed = False
        self.failsafe = False
        self.messages: list[str] = []
        self._setpoint: Setpoint | None = None
        self._last_sp_t = -math.inf
        self._stream_start_t = math.inf
        self._route: list[F64] = []
        self._home: F64 | None = None
        self._on_ground = True
        self._failsafe_t = 0.0
        self._hold_pos: F64 | None = None
        self._hold_yaw = 0.0
        self._takeoff_z = 0.0
        self._armed_t = 0.0
        self._landed_t: float | None = None
        self._flown = False
        self._t = 0.0

    # ---------------------------------------------------------------- commands
    def arm(self, t: float, landed: bool, force: bool = False) -> CommandResult:
        if self.crashed:
            self._say("Arming denied: vehicle crashed")
            return CommandResult.DENIED
        if self.armed:
            return CommandResult.ACCEPTED
        if not landed and not force:
            return CommandResult.DENIED
        self.armed = True
        self._armed_t = t
        self._flown = not landed
        self._landed_t = None
        self._say("Armed")
        return CommandResult.ACCEPTED

    def disarm(self, landed: bool, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult.ACCEPTED
        if not landed and not force:
            self._say("Disarming denied: not landed")
            return CommandResult.DENIED
        self.armed = False
        self._say("Disarmed")
        return CommandResult.ACCEPTED

    def set_mode(self, mode: Mode, t: float, est_pos: F64, est_yaw: float) -> CommandResult:
        if self.crashed:
            return CommandResult.DENIED
        if mode == Mode.OFFBOARD and self.params.guided:
            self.mode = mode
            self.failsafe = False
            self._setpoint = None  # GUIDED starts by holding where it is
            self._hold(est_pos, est_yaw)
            return CommandResult.ACCEPTED
        if mode == Mode.OFFBOARD and not self.offboard_ready(t):
            self._say("Switching to Offboard denied: no setpoint stream")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == Mode.TAKEOFF:
            return self.takeoff(t, est_pos, est_yaw, None)
        if mode == Mode.RTL:
            return self.return_to_launch(est_pos, est_yaw)
        self.mode = mode
        self.failsafe = False
        if mode in (Mode.HOLD, Mode.POSCTL):
            self._hold(est_pos, est_yaw)
        return CommandResult.ACCEPTED

    def takeoff(self, t: float, est_pos: F64, est_yaw: float, altitude: float | None) -> CommandResult:
        if self.crashed:
            return CommandResult.DENIED
        if not self.armed:
            self._say("Takeoff denied: disarmed")
            return CommandResult.DENIED
        if self.params.guided and self.mode != Mode.OFFBOARD:
            self._say("Takeoff denied: not in GUIDED")
            return CommandResult.DENIED
        alt = self.params.takeoff_alt if altitude is None or not math.isfinite(altitude) or altitude <= 0 else altitude
        self._takeoff_z = float(est_pos[2]) + alt
        self._hold(est_pos, est_yaw)
        self.mode = Mode.TAKEOFF
        self.failsafe = False
        return CommandResult.ACCEPTED

    def offboard_ready(self, t: float) -> bool:
        """Whether OFFBOARD may be entered: the setpoint stream is live and ``offboard_stream_s`` old."""
        p = self.params
        live = t - self._last_sp_t <= p.offboard_loss_s
        return live and t - self._stream_start_t >= p.offboard_stream_s

    def return_to_launch(self, est_pos: F64, est_yaw: float) -> CommandResult:
        """Enter AUTO.RTL: fly the planned route home, then land there.

        Refused (DENIED) when disarmed or on the ground, as there is nothing to return from.
        With no clear route home it lands where it is and says so.
        """
        if self.crashed:
            return CommandResult.DENIED
        if not self.armed or self._on_ground:
            self._say("RTL denied: not flying")
            return CommandResult.DENIED
        if self.planner is not None:
            route = self.planner(np.asarray(est_pos, dtype=np.float64))
        else:
            home = self._home if self._home is not None else np.asarray(est_pos, dtype=np.float64)
            route = [np.array([home[0], home[1], max(float(est_pos[2]), float(home[2]) + 0.5)])]
        self.failsafe = False
        if route is None:
            self._say("RTL: no clear route home, landing")
            return self.land(est_pos, est_yaw)
        self._route = [np.asarray(w, dtype=np.float64).copy() for w in route]
        self._hold(est_pos, est_yaw)
        self.mode = Mode.RTL
        self._say(f"RTL: returning home, {len(self._route)} waypoint(s)")
        return CommandResult.ACCEPTED

    def land(self, est_pos: F64, est_yaw: float) -> CommandResult:
        if self.crashed:
            return CommandResult.DENIED
        self._hold(est_pos, est_yaw)
        self.mode = Mode.LAND
        return CommandResult.ACCEPTED

    def setpoint(self, sp: Setpoint, t: float) -> None:
        """Record an offboard setpoint (streamed; it counts for the loss timer in any mode)."""
        if t - self._last_sp_t > self.params.offboard_loss_s:
            self._stream_start_t = t  # a new stream: the previous one broke (or there was none)
        self._setpoint = sp
        self._last_sp_t = t

    def crash(self) -> None:
        if not self.crashed:
            self.crashed = True
            self.armed = False
            self._say("Crash detected: collision")

    # ---------------------------------------------------------------- the tick
    def update(
        self, t: float, est_pos: F64, est_yaw: float, true_yaw: float, landed: bool
    ) -> tuple[float, float, float, float]:
        """Advance timers and return the body-frame command ``(forward, left, up, yaw_rate)``.

        Args:
            t: vehicle time, s.
            est_pos: estimated position (what PX4's EKF believes), world ENU.
            est_yaw: estimated yaw.
            true_yaw: the airframe's yaw, to express world velocities in the body frame.
            landed: whether the airframe rests on a floor.
        """
        self._t = t
        self._on_ground = landed
        p = self.params
        if self.crashed or not self.armed:
            return (0.0, 0.0, 0.0, 0.0)
        if self._home is None or (landed and not self._flown):
            self._home = np.array(est_pos, dtype=np.float64).copy()
        if landed:
            if self._landed_t is None:
                self._landed_t = t
            if self._flown and t - self._landed_t >= p.disarm_land_s:
                self.disarm(landed=True)
                self._say("Auto-disarmed after landing")
                return (0.0, 0.0, 0.0, 0.0)
            if not self._flown and t - self._armed_t >= p.disarm_preflight_s:
                self.disarm(landed=True)
                self._say("Auto-disarmed: no take-off")
                return (0.0, 0.0, 0.0, 0.0)
        else:
            self._landed_t = None
            self._flown = True

        if self.mode == Mode.OFFBOARD and p.guided:
            return self._guided(t, est_pos, est_yaw, true_yaw, landed)
        if self.mode == Mode.OFFBOARD and t - self._last_sp_t > p.offboard_loss_s:
            self.failsafe = True
            self._failsafe_t = t
            self.mode = Mode.HOLD
            self._hold(est_pos, est_yaw)
            self._say("Failsafe: offboard setpoints lost, holding")
        if self.failsafe and self.mode == Mode.HOLD and t - self._failsafe_t >= p.failsafe_land_s:
            self.mode = Mode.LAND
            self._say("Failsafe: landing")

        v_world = np.zeros(3)
        yaw_rate = 0.0
        if self.mode == Mode.OFFBOARD and self._setpoint is not None:
            sp = self._setpoint
            if sp.kind == SetpointKind.VELOCITY:
                v_world = np.array(sp.vector, dtype=np.float64)
            else:
                v_world = self._toward(np.array(sp.vector, dtype=np.float64), est_pos)
            if sp.yaw_rate is not None:
                yaw_rate = sp.yaw_rate
            elif sp.yaw is not None:
                yaw_rate = p.yaw_gain * _wrap(sp.yaw - est_yaw)
        elif self.mode == Mode.RTL:
            v_world = self._rtl_velocity(est_pos)
            yaw_rate = p.yaw_gain * _wrap(self._hold_yaw - est_yaw)
        elif self.mode in (Mode.HOLD, Mode.POSCTL, Mode.TAKEOFF, Mode.LAND):
            if self._hold_pos is None:
                self._hold(est_pos, est_yaw)
            assert self._hold_pos is not None
            target = self._hold_pos.copy()
            if self.mode == Mode.TAKEOFF:
                target[2] = self._takeoff_z
            v_world = self._toward(target, est_pos)
            if self.mode == Mode.TAKEOFF:
                v_world[2] = min(p.takeoff_speed, max(-p.takeoff_speed, p.pos_gain * (self._takeoff_z - est_pos[2])))
                v_world[2] = max(v_world[2], 0.1) if self._takeoff_z - est_pos[2] > 0.05 else v_world[2]
                if abs(self._takeoff_z - est_pos[2]) < 0.05:
                    self.mode = Mode.OFFBOARD if p.guided else Mode.HOLD
                    if p.guided:
                        self._setpoint = None  # GUIDED holds after a take-off until told otherwise
                    self._hold_pos = np.array([target[0], target[1], self._takeoff_z])
                    self._say("Takeoff complete, holding")
            elif self.mode == Mode.LAND:
                v_world[2] = -p.land_speed
            yaw_rate = p.yaw_gain * _wrap(self._hold_yaw - est_yaw)
        c, s = math.cos(true_yaw), math.sin(true_yaw)
        fwd = c * v_world[0] + s * v_world[1]
        left = -s * v_world[0] + c * v_world[1]
        return (float(fwd), float(left), float(v_world[2]), float(yaw_rate))

    def _guided(
        self, t: float, est_pos: F64, est_yaw: float, true_yaw: float, landed: bool
    ) -> tuple[float, float, float, float]:
        """ArduCopter GUIDED: fly a fresh setpoint; hold when it is stale, absent, or on the ground."""
        p = self.params
        sp = self._setpoint
        fresh = sp is not None and t - self._last_sp_t <= p.guided_timeout_s
        if landed or not fresh:
            if self._hold_pos is None or fresh:
                self._hold(est_pos, est_yaw)
            if landed:
                return (0.0, 0.0, 0.0, 0.0)  # velocity setpoints are ignored on the ground
            assert self._hold_pos is not None
            v_world = self._toward(self._hold_pos, est_pos)
            yaw_rate = p.yaw_gain * _wrap(self._hold_yaw - est_yaw)
        else:
            assert sp is not None
            self._hold_pos = None
            if sp.kind == SetpointKind.VELOCITY:
                v_world = np.array(sp.vector, dtype=np.float64)
            else:
                v_world = self._toward(np.array(sp.vector, dtype=np.float64), est_pos)
            yaw_rate = sp.yaw_rate if sp.yaw_rate is not None else 0.0
            if sp.yaw_rate is None and sp.yaw is not None:
                yaw_rate = p.yaw_gain * _wrap(sp.yaw - est_yaw)
        c, s = math.cos(true_yaw), math.sin(true_yaw)
        return (
            float(c * v_world[0] + s * v_world[1]),
            float(-s * v_world[0] + c * v_world[1]),
            float(v_world[2]),
            float(yaw_rate),
        )

    # ---------------------------------------------------------------- helpers
    @property
    def landed_state_hint(self) -> str:
        """``"takeoff"``, ``"landing"`` or ``""`` for EXTENDED_SYS_STATE."""
        if self.mode == Mode.RTL and not self._route:
            return "landing"
        return {Mode.TAKEOFF: "takeoff", Mode.LAND: "landing"}.get(self.mode, "")

    @property
    def route(self) -> list[F64]:
        """The RTL waypoints not reached yet (world ENU)."""
        return [w.copy() for w in self._route]

    def drain_messages(self) -> list[str]:
        out, self.messages = self.messages, []
        return out

    def _hold(self, est_pos: F64, est_yaw: float) -> None:
        self._hold_pos = np.array(est_pos, dtype=np.float64).copy()
        self._hold_yaw = float(est_yaw)

    def _toward(self, target: F64, est_pos: F64, max_speed: float | None = None) -> F64:
        p = self.params
        limit = p.hold_speed_max if max_speed is None else max_speed
        v = p.pos_gain * (target - est_pos)
        n = float(np.linalg.norm(v))
        if n > limit:
            v *= limit / n
        return v

    def _rtl_velocity(self, est_pos: F64) -> F64:
        """Fly the route at ``rtl_speed``; past its last waypoint, descend there at the land speed."""
        p = self.params
        while self._route and float(np.linalg.norm(self._route[0] - est_pos)) < p.rtl_accept_radius:
            reached = self._route.pop(0)
            if not self._route:
                self._hold_pos = reached.copy()
                self._say("RTL: home reached, landing")
        if self._route:
            return self._toward(self._route[0], est_pos, p.rtl_speed)
        assert self._hold_pos is not None
        v = self._toward(self._hold_pos, est_pos)
        v[2] = -p.land_speed
        return v

    def _say(self, text: str) -> None:
        self.messages.append(text)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
