"""The deployed flight stack in lock step with the simulator: one UAV, no sockets, no waiting.

The deployed stack is what ``coopsar agent`` flies: the guidance policy, the safety layer
and the path follower, run here by the agent's own :class:`agents.loop.OnboardLoop` (its
``step``: pose estimate from the altitude filter, phases, pure pursuit along the graph
edge, the stall and approach tracker, the safety layer). Only the links are replaced, by
in-process lock-step stand-ins: :class:`LockstepVehicle` turns the loop's world-frame
velocity setpoints into body commands for :class:`sim.dynamics.Quadrotor` (PX4's offboard
velocity mode), :class:`LockstepSensors` renders the SITL's sensors
(:class:`sim.sitl.suite.SensorSuite`: forward depth, planar scan, downward depth, IMU,
SLAM odometry) each control tick, and :class:`QueueLink` hands the loop the assignments
it is given, as the ground station would. Vehicle time advances one control tick per
:meth:`LockstepFlight.tick`, so a flight is reproducible from its seed and costs no
wall-clock waiting.

Used by ``coopsar bench gaps`` (:mod:`agents.bench_gaps`) and ``coopsar eval guidance
--stack deployed`` (:mod:`agents.guidance.training.deployed`).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from agents.sensors import SensorFrame
from coopsar import protocol as P
from coopsar.frames import world_to_body
from coopsar.scenario import Scenario

PolicyKind = Literal["learned", "apf"]


class LockstepVehicle:
    """The autopilot interface the loop uses, over one :class:`Quadrotor` (offboard velocity mode).

    The loop's world-frame (ENU) velocity setpoint is rotated into the body frame with the
    vehicle's yaw and held until the next one; :meth:`advance` steps the physics.
    """

    def __init__(self, quad: Any) -> None:
        self.quad = quad
        self.cmd = np.zeros(4)
        self.t = 0.0
        self.firmware = "lockstep"
        self.dz = 0.0  # vertical displacement since the sensors last read it (the IMU's integral)

    def telemetry(self) -> Any:
        from agents.autopilot import Telemetry

        q = self.quad
        return Telemetry(
            position=q.pos[0].copy(),
            velocity=q.vel[0].copy(),
            yaw=float(q.yaw[0]),
            roll=0.0,
            pitch=0.0,
            yaw_rate=float(q.yaw_rate[0]),
            armed=True,
            mode="OFFBOARD",
            landed_state="on_ground" if q.landed[0] else "in_air",
            battery_remaining=100,
            voltage=24.0,
            distance_bottom=float("nan"),
            vehicle_time_s=self.t,
            heartbeat_age_s=0.0,
            crashed=bool(q.collided[0]),
        )

    def set_velocity(self, velocity_enu: tuple[float, float, float], yaw_rate: float) -> None:
        self.cmd = np.append(world_to_body(velocity_enu, float(self.quad.yaw[0])), float(yaw_rate))

    def advance(self, dt: float) -> None:
        z0 = float(self.quad.pos[0, 2])
        self.quad.step(self.cmd[None], dt)
        self.dz += float(self.quad.pos[0, 2]) - z0
        self.t += dt

    def send_vision_pose(self, *_args: Any) -> None:
        pass

    def arm(self) -> None:
        pass

    def start_offboard(self) -> None:
        pass

    def stream(self, _on: bool) -> None:
        pass

    def disarm(self) -> None:
        pass


class LockstepSensors:
    """The SITL vehicle's sensor frame of the current vehicle time, one per :meth:`read`."""

    def __init__(self, vehicle: LockstepVehicle, suite: Any, dt: float) -> None:
        self.vehicle, self.suite, self.dt = vehicle, suite, dt
        self._t: float | None = None

    def read(self, _timeout_s: float) -> SensorFrame:
        """The frame now; its ``imu_dz`` is the motion since the last read plus this IMU sample's error
        over that interval (several physics ticks when the loop skipped some, as a late agent does)."""
        q, s, v = self.vehicle.quad, self.suite, self.vehicle
        slam = s.step_slam(q, self.dt)
        vz, att = s.step_imu(q, self.dt)
        span = 0.0 if self._t is None else v.t - self._t
        imu_dz = None if self._t is None else v.dz + (vz - float(q.vel[0, 2])) * span
        self._t, v.dz = v.t, 0.0
        return SensorFrame(
            t=self.vehicle.t,
            slam_pose=(float(slam.pos[0]), float(slam.pos[1]), float(slam.pos[2]), float(slam.yaw)),
            depth=s.forward_depth(q),
            scan=s.planar_scan(q),
            down_depth=s.down_depth(q),
            imu_vz=vz,
            roll=float(att[0]),
            pitch=float(att[1]),
            imu_dz=imu_dz,
        )

    def close(self) -> None:
        pass


@dataclass
class _LinkStats:
    scans_sent: int = 0
    scans_acked: int = 0


class QueueLink:
    """The ground link as far as flights need it: connected, queued assignments, replies dropped."""

    def __init__(self) -> None:
        self.pending: list[Any] = []
        self.connected = True
        self.stats = _LinkStats()
        self.sent: list[Any] = []

    def poll(self) -> list[Any]:
        out, self.pending = self.pending, []
        return out

    def send(self, msg: Any) -> None:
        self.sent.append(msg)

    def send_telemetry(self, _msg: Any) -> None:
        pass

    def send_scan(self, *_args: Any) -> None:
        self.stats.scans_sent += 1

    def close(self) -> None:
        pass


def load_policy(policy: PolicyKind = "learned", weights: str | None = None) -> tuple[Any, tuple[int, int] | None]:
    """The guidance policy and its depth input shape, as ``coopsar agent`` builds them."""
    from agents.guidance.policy import ApfPolicy, GuidancePolicy

    if policy == "apf":
        return ApfPolicy(), None
    import torch

    torch.set_num_threads(1)
    loaded = GuidancePolicy.load(weights)
    return loaded, loaded.depth_shape


def deployed_safety(radius: float) -> Any:
    """The safety layer as ``coopsar agent`` configures it, for a UAV of ``radius`` metres."""
    from agents.safety import SafetyConfig, SafetyLayer

    base = SafetyConfig(min_floor_clearance=0.6)
    if "radius" in SafetyConfig.__dataclass_fields__:
        base = replace(base, radius=radius)
    return SafetyLayer(base)


@dataclass(frozen=True)
class FlightConfig:
    """How the stack is set up: the policy, the UAV radius and the control rate.

    Attributes:
        policy: ``learned`` (the shipped weights, as ``coopsar agent`` flies by default) or ``apf``.
        radius: the UAV's collision radius, metres (the simulator's and the safety layer's).
        rate_hz: control rate (the agent's default 15 Hz).
        speed: assignment cruise speed, m/s.
        late_tick_p, late_tick_max_s: CPU starvation, emulated: before a tick, with
            probability ``late_tick_p`` the loop misses 2 ticks up to ``late_tick_max_s``
            seconds (uniform) while the physics and the IMU run on. The vehicle flies the
            last setpoint meanwhile, for at most ``stale_hover_s`` (the agent's
            ``setpoint_max_age_s``: its stream then sends a hover), as ``coopsar agent``
            does when its process gets no CPU. ``0``: every tick on time.
    """

    policy: PolicyKind = "learned"
    radius: float = 0.4
    rate_hz: float = 15.0
    speed: float = 0.6
    late_tick_p: float = 0.0
    late_tick_max_s: float = 0.0
    stale_hover_s: float = 0.4

    def __post_init__(self) -> None:
        if not 0.0 <= self.late_tick_p <= 1.0:
            raise ValueError(f"late_tick_p must be in [0, 1], got {self.late_tick_p}")
        if self.late_tick_p > 0.0 and not self.late_tick_max_s >= 2.0 / self.rate_hz:
            raise ValueError(
                f"late_tick_max_s must be at least two control ticks ({2.0 / self.rate_hz:.3f} s), "
                f"got {self.late_tick_max_s}"
            )


class LockstepFlight:
    """One UAV flying the agent's loop over one scenario, started hovering at ``start``.

    Args:
        scenario: the geometry flown (the simulator's scene).
        start: world position of the UAV, hovering; the floor under it is the altitude filter's home.
        yaw: start heading, radians.
        policy, depth_shape: from :func:`load_policy`.
        seed: the sensor-noise seed.
    """

    def __init__(
        self,
        scenario: Scenario,
        start: ArrayLike,
        yaw: float,
        policy: Any,
        depth_shape: tuple[int, int] | None,
        seed: int,
        cfg: FlightConfig | None = None,
    ) -> None:
        from agents.altitude import AltitudeFilter
        from agents.loop import EventLog, LoopConfig, OnboardLoop
        from coopsar.geometry import Boxes, floor_height
        from sim.dynamics import Quadrotor, QuadrotorParams
        from sim.scene import SimScene
        from sim.sitl.suite import SensorSuite, SuiteParams

        self.cfg = cfg = cfg or FlightConfig()
        p0 = np.asarray(start, dtype=np.float64)
        scene = SimScene.from_scenario(scenario)
        self.boxes = Boxes.from_scenario(scenario)
        self.quad = Quadrotor(1, scene, QuadrotorParams(radius=cfg.radius))
        self.quad.reset([0], p0[None], [yaw])
        self.dt = 1.0 / cfg.rate_hz
        self.vehicle = LockstepVehicle(self.quad)
        sensors = LockstepSensors(self.vehicle, SensorSuite(scene, SuiteParams(), seed=seed), self.dt)
        self.link = QueueLink()
        loop_cfg = LoopConfig(
            uav_id="u1",
            rate_hz=cfg.rate_hz,
            time_scale=1e-6,  # vehicle time is the lock-step clock: wall time between ticks counts for nothing
            lookahead=1.0 if cfg.policy == "apf" else 3.0,  # as ``coopsar agent`` sets it
            trace_hz=cfg.rate_hz,  # every command's overrides, to count the emergency back-offs
        )
        self.events = EventLog("u1", stream=io.StringIO())
        floor = float(floor_height(p0[None], self.boxes, ground=scenario.arena.min[2])[0])
        self.loop = OnboardLoop(
            loop_cfg,
            self.vehicle,  # type: ignore[arg-type]
            self.link,  # type: ignore[arg-type]
            sensors,
            policy,
            deployed_safety(cfg.radius),
            AltitudeFilter(home_floor_z=floor, initial_z=float(p0[2])),
            self.events,
            depth_shape,
        )
        self._next_id = 1
        self.min_margin = math.inf
        self._late_rng = np.random.default_rng(seed + 7919)
        self.late_ticks = 0

    def assign(self, path: list[tuple[str, ArrayLike]], task: str, mission: str = "eval") -> None:
        """Queue an assignment to fly ``path`` (node id, world position) to the task node ``task``."""
        points = [P.PathPoint(node=n, position=tuple(float(v) for v in pos)) for n, pos in path]
        self.link.pending.append(
            P.Assignment(assignment_id=self._next_id, mission_id=mission, task=task, path=points, speed=self.cfg.speed)
        )
        self._next_id += 1

    def tick(self) -> None:
        """One control tick of the loop, then (unless it crashed) one tick of the physics.

        With :attr:`FlightConfig.late_tick_p`, the tick may come late (see there).
        """
        if self.cfg.late_tick_p > 0.0 and self._late_rng.random() < self.cfg.late_tick_p:
            self._miss_ticks()
            if self.collided:
                return
        self.loop.step(timeout_s=0.0)
        if not self.collided:
            self.advance()

    def _miss_ticks(self) -> None:
        """Run the physics for the ticks a starved agent misses; the stale setpoint becomes a hover."""
        most = max(2, int(self.cfg.late_tick_max_s * self.cfg.rate_hz))
        held = self.vehicle.cmd.copy()
        self.late_ticks += 1
        for k in range(int(self._late_rng.integers(2, most + 1))):
            if (k + 1) * self.dt > self.cfg.stale_hover_s:
                self.vehicle.cmd = np.zeros(4)
            self.advance()
            if self.collided:
                break
        self.vehicle.cmd = held

    def advance(self) -> None:
        """One tick of the physics; track the smallest margin between the UAV's sphere and a box."""
        from coopsar.geometry import clearance

        self.vehicle.advance(self.dt)
        self.min_margin = min(self.min_margin, float(clearance(self.quad.pos[:1], self.boxes)[0]) - self.cfg.radius)

    @property
    def t(self) -> float:
        return self.vehicle.t

    @property
    def collided(self) -> bool:
        return bool(self.quad.collided[0])

    @property
    def position(self) -> np.ndarray:
        return self.quad.pos[0].copy()

    def emergency_ticks(self) -> int:
        """Control ticks whose command the safety layer's emergency back-off changed."""
        return sum(e["event"] == "trace" and "emergency" in e["overrides"] for e in self.events.events)
