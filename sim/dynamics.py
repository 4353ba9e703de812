"""Batched quadrotor dynamics under body-frame velocity commands.

The vehicle is what the guidance policy and the SITL autopilot see through PX4's velocity
controller: a command of forward, lateral and vertical velocity plus yaw rate (body frame
FLU, world z up) that the airframe follows with momentum. Each velocity axis obeys an
underdamped second-order response ``v'' + 2 zeta w_n v' + w_n^2 v = w_n^2 v_cmd`` with the
acceleration clipped (horizontal norm and vertical separately), so a step overshoots by
``exp(-pi zeta / sqrt(1 - zeta^2))`` (about 10 % at the default ``zeta = 0.6``) and a fast
approach carries the vehicle past where it was told to stop, as the paper's UAVs did. Yaw
rate follows a first-order lag with an angular-acceleration limit.

Contact: the ground is the plane ``z = arena.min[2]``; platform tops are floors too, for a
vehicle at or above the top (:func:`coopsar.geometry.floor_height` semantics: a vehicle
flying under a mezzanine slab has the ground below it, and the slab is a ceiling). Reaching the floor while descending
lands the vehicle (``landed``: velocities zero, commands other than a climb above
``takeoff_climb`` ignored); a touchdown faster than ``max_touchdown_speed`` is a crash.

Collision: the vehicle is a sphere of ``radius`` about ``pos``; it collides when that
sphere touches any box (distance to the box ``<= radius``) or leaves the arena bounds. A
platform counts only while the vehicle is below its top: contact with a platform's top
from above is landing, not a crash. After a collision the vehicle is frozen
(``collided`` stays True until reset), which ends an env episode and is the SITL's crash.

All state is ``(N, ...)`` arrays and one numba kernel steps every vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.scene import SimScene

F64 = NDArray[np.float64]
GRAVITY = 9.80665


@dataclass(frozen=True)
class QuadrotorParams:
    """A ~4 kg, 1 m-class quadrotor (motor-to-motor ~0.8 m with props) under PX4 velocity control.

    Attributes:
        mass: take-off mass, kg (documentation and the SITL battery model; the velocity-loop
            response below is what mass and thrust produce through PX4's controller).
        radius: collision sphere radius, m (half the 0.8 m span).
        vel_natural_freq: natural frequency ``w_n`` of the closed velocity loop, rad/s.
            3.5 rad/s gives a 10-90 % rise of ~0.5 s, typical of PX4's default MPC gains on
            a heavy frame.
        vel_damping: damping ratio ``zeta`` (< 1: underdamped). 0.6 gives ~9.5 % overshoot.
        accel_max_xy: horizontal acceleration limit, m/s^2 (PX4 MPC_ACC_HOR default 3).
        accel_max_z: vertical acceleration limit, m/s^2 (PX4 MPC_ACC_UP_MAX/DOWN ~ 3-4).
        speed_max_xy: horizontal command limit, m/s.
        speed_max_z: vertical command limit, m/s.
        yaw_rate_tau: yaw-rate lag time constant, s.
        yaw_accel_max: yaw angular-acceleration limit, rad/s^2.
        yaw_rate_max: yaw-rate command limit, rad/s (PX4 MPC_YAWRAUTO_MAX ~ 45 deg/s .. 2 rad/s).
        physics_dt: integration step, s; callers' steps are split into substeps of at most this.
        takeoff_climb: a landed vehicle lifts off when commanded to climb faster, m/s.
        max_touchdown_speed: faster vertical touchdowns are crashes, m/s.
    """

    mass: float = 4.0
    radius: float = 0.4
    vel_natural_freq: float = 3.5
    vel_damping: float = 0.6
    accel_max_xy: float = 3.0
    accel_max_z: float = 3.0
    speed_max_xy: float = 2.0
    speed_max_z: float = 1.0
    yaw_rate_tau: float = 0.15
    yaw_accel_max: float = 6.0
    yaw_rate_max: float = 2.0
    physics_dt: float = 0.02
    takeoff_climb: float = 0.05
    max_touchdown_speed: float = 1.5

    def __post_init__(self) -> None:
        for name in (
            "mass",
            "radius",
            "vel_natural_freq",
            "vel_damping",
            "accel_max_xy",
            "accel_max_z",
            "speed_max_xy",
            "speed_max_z",
            "yaw_rate_tau",
            "yaw_accel_max",
            "yaw_rate_max",
            "physics_dt",
            "max_touchdown_speed",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"QuadrotorParams.{name} must be > 0, got {getattr(self, name)}")

    def overshoot(self) -> float:
        """Fractional overshoot of an unsaturated velocity step (``exp(-pi zeta / sqrt(1 - zeta^2))``)."""
        z = self.vel_damping
        return 0.0 if z >= 1.0 else math.exp(-math.pi * z / math.sqrt(1.0 - z * z))

    def as_array(self) -> F64:
        return np.array(
            [
                self.vel_natural_freq,
                self.vel_damping,
                self.accel_max_xy,
                self.accel_max_z,
                self.speed_max_xy,
                self.speed_max_z,
                self.yaw_rate_tau,
                self.yaw_accel_max,
                self.yaw_rate_max,
                self.radius,
                self.takeoff_climb,
                self.max_touchdown_speed,
            ]
        )


#: A platform top this far above the vehicle still counts as its floor (it rests exactly on it).
FLOOR_TOLERANCE = 1e-6


@nb.njit(cache=True, inline="always")
def floor_at(x: float, y: float, z: float, lo: F64, hi: F64, is_floor: NDArray[np.bool_], ground_z: float) -> float:
    """Floor height under ``(x, y, z)``: the ground or the highest platform top at or below ``z``
    (inclusive edges; ``z = inf`` gives the floor seen from above)."""
    f = ground_z
    for b in range(lo.shape[0]):
        if (
            is_floor[b]
            and lo[b, 0] <= x <= hi[b, 0]
            and lo[b, 1] <= y <= hi[b, 1]
            and f < hi[b, 2] <= z + FLOOR_TOLERANCE
        ):
            f = hi[b, 2]
    return f


@nb.njit(cache=True, inline="always")
def touches(
    x: float, y: float, z: float, radius: float, lo: F64, hi: F64, is_floor: NDArray[np.bool_], blo: F64, bhi: F64
) -> bool:
    """True when a sphere at ``(x, y, z)`` touches a box (platform tops excepted) or leaves the bounds."""
    if x < blo[0] or x > bhi[0] or y < blo[1] or y > bhi[1] or z > bhi[2]:
        return True
    r2 = radius * radius
    for b in range(lo.shape[0]):
        if is_floor[b] and z >= hi[b, 2]:
            continue
        gx = max(lo[b, 0] - x, 0.0, x - hi[b, 0])
        gy = max(lo[b, 1] - y, 0.0, y - hi[b, 1])
        gz = max(lo[b, 2] - z, 0.0, z - hi[b, 2])
        if gx * gx + gy * gy + gz * gz <= r2:
            return True
    return False


@nb.njit(cache=True)
def _step_kernel(
    pos: F64,
    vel: F64,
    acc: F64,
    yaw: F64,
    yaw_rate: F64,
    landed: NDArray[np.bool_],
    collided: NDArray[np.bool_],
    cmd: F64,
    active: NDArray[np.bool_],
    dt: float,
    n_sub: int,
    pv: F64,
    lo: F64,
    hi: F64,
    is_floor: NDArray[np.bool_],
    ground_z: float,
    blo: F64,
    bhi: F64,
) -> None:
    wn, zeta, amax_xy, amax_z = pv[0], pv[1], pv[2], pv[3]
    vmax_xy, vmax_z, tau, yacc_max, yr_max = pv[4], pv[5], pv[6], pv[7], pv[8]
    radius, takeoff, touchdown_max = pv[9], pv[10], pv[11]
    h = dt / n_sub
    for i in range(pos.shape[0]):
        if not active[i] or collided[i]:
            continue
        cf, cl = cmd[i, 0], cmd[i, 1]
        n_xy = math.sqrt(cf * cf + cl * cl)
        if n_xy > vmax_xy:
            cf *= vmax_xy / n_xy
            cl *= vmax_xy / n_xy
        cz = min(max(cmd[i, 2], -vmax_z), vmax_z)
        cr = min(max(cmd[i, 3], -yr_max), yr_max)
        for _ in range(n_sub):
            if landed[i]:
                if cz > takeoff:
                    landed[i] = False
                else:
                    for a in range(3):
                        vel[i, a] = 0.0
                        acc[i, a] = 0.0
                    yaw_rate[i] = 0.0
                    pos[i, 2] = floor_at(pos[i, 0], pos[i, 1], pos[i, 2], lo, hi, is_floor, ground_z)
                    continue
            z_before = pos[i, 2]  # the floor is the surface under the vehicle before this substep
            c = math.cos(yaw[i])
            s = math.sin(yaw[i])
            target0 = c * cf - s * cl
            target1 = s * cf + c * cl
            for a in range(3):
                tgt = target0 if a == 0 else (target1 if a == 1 else cz)
                acc[i, a] += h * (wn * wn * (tgt - vel[i, a]) - 2.0 * zeta * wn * acc[i, a])
            a_xy = math.sqrt(acc[i, 0] ** 2 + acc[i, 1] ** 2)
            if a_xy > amax_xy:
                acc[i, 0] *= amax_xy / a_xy
                acc[i, 1] *= amax_xy / a_xy
            acc[i, 2] = min(max(acc[i, 2], -amax_z), amax_z)
            for a in range(3):
                vel[i, a] += h * acc[i, a]
                pos[i, a] += h * vel[i, a]
            ydd = min(max((cr - yaw_rate[i]) / tau, -yacc_max), yacc_max)
            yaw_rate[i] += h * ydd
            yaw[i] = (yaw[i] + h * yaw_rate[i] + math.pi) % (2.0 * math.pi) - math.pi
            f = floor_at(pos[i, 0], pos[i, 1], z_before, lo, hi, is_floor, ground_z)
            if pos[i, 2] <= f:
                if -vel[i, 2] > touchdown_max:
                    collided[i] = True
                pos[i, 2] = f
                landed[i] = True
                for a in range(3):
                    vel[i, a] = 0.0
                    acc[i, a] = 0.0
                yaw_rate[i] = 0.0
            if touches(pos[i, 0], pos[i, 1], pos[i, 2], radius, lo, hi, is_floor, blo, bhi):
                collided[i] = True
            if collided[i]:
                for a in range(3):
                    vel[i, a] = 0.0
                    acc[i, a] = 0.0
                yaw_rate[i] = 0.0
                break


@nb.njit(cache=True)
def _touching(pos: F64, radius: float, lo: F64, hi: F64, is_floor: NDArray[np.bool_], blo: F64, bhi: F64, out):
    for i in range(pos.shape[0]):
        out[i] = touches(pos[i, 0], pos[i, 1], pos[i, 2], radius, lo, hi, is_floor, blo, bhi)


@nb.njit(cache=True)
def _floors(p: F64, lo: F64, hi: F64, is_floor: NDArray[np.bool_], ground_z: float, out: F64) -> None:
    for i in range(p.shape[0]):
        out[i] = floor_at(p[i, 0], p[i, 1], p[i, 2], lo, hi, is_floor, ground_z)


class Quadrotor:
    """``N`` quadrotors in one scene, stepped together.

    State (world frame ENU, all ``(N, ...)`` float64 / bool arrays, public and mutable):
    ``pos``, ``vel``, ``acc`` (the velocity loop's second state), ``yaw``, ``yaw_rate``,
    ``landed``, ``collided``.

    Args:
        n: number of vehicles.
        scene: the geometry.
        params: airframe parameters (shared by all vehicles).
    """

    def __init__(self, n: int, scene: SimScene, params: QuadrotorParams | None = None) -> None:
        if n < 1:
            raise ValueError(f"need at least one vehicle, got n={n}")
        self.n = n
        self.scene = scene
        self.params = params or QuadrotorParams()
        self._pv = self.params.as_array()
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.yaw = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.landed = np.zeros(n, dtype=bool)
        self.collided = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)

    def reset(self, idx: ArrayLike, pos: ArrayLike, yaw: ArrayLike, landed: bool | ArrayLike = False) -> None:
        """Place vehicles ``idx`` at rest at ``pos`` ``(k, 3)`` with ``yaw`` ``(k,)``.

        A vehicle placed touching geometry is flagged ``collided`` at once.
        """
        i = np.atleast_1d(np.asarray(idx, dtype=np.int64))
        self.pos[i] = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
        self.yaw[i] = np.asarray(yaw, dtype=np.float64)
        self.vel[i] = 0.0
        self.acc[i] = 0.0
        self.yaw_rate[i] = 0.0
        self.landed[i] = np.asarray(landed, dtype=bool)
        self.collided[i] = self.touching()[i]

    def step(self, cmd: ArrayLike, dt: float, active: NDArray[np.bool_] | None = None) -> None:
        """Advance by ``dt`` seconds under ``cmd`` ``(N, 4)``: forward, left, up velocity (m/s) and
        yaw rate (rad/s, CCW), body frame; commands are clipped to the airframe limits.

        Args:
            cmd: the commands, held for the whole step.
            dt: step length, s (split into substeps of at most ``params.physics_dt``).
            active: optional ``(N,)`` mask of vehicles to advance (the others are untouched).
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        c = np.ascontiguousarray(np.asarray(cmd, dtype=np.float64).reshape(self.n, 4))
        if not np.all(np.isfinite(c)):
            raise ValueError("velocity commands must be finite")
        n_sub = max(1, math.ceil(dt / self.params.physics_dt - 1e-9))
        s = self.scene
        _step_kernel(
            self.pos,
            self.vel,
            self.acc,
            self.yaw,
            self.yaw_rate,
            self.landed,
            self.collided,
            c,
            self._all if active is None else np.ascontiguousarray(active, dtype=bool),
            float(dt),
            n_sub,
            self._pv,
            s.lo,
            s.hi,
            s.is_floor,
            s.ground_z,
            s.bounds_lo,
            s.bounds_hi,
        )

    def touching(self) -> NDArray[np.bool_]:
        """``(N,)`` True where the collision sphere touches geometry now."""
        out = np.zeros(self.n, dtype=bool)
        s = self.scene
        _touching(self.pos, self.params.radius, s.lo, s.hi, s.is_floor, s.bounds_lo, s.bounds_hi, out)
        return out

    def floor_z(self) -> F64:
        """``(N,)`` floor height under each vehicle (a platform above it is a ceiling, not its floor)."""
        return floor_heights(self.pos, self.scene)

    def body_velocity(self) -> F64:
        """``(N, 3)`` velocity in the body frame (FLU: forward, left, up)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        v = self.vel
        return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=-1)

    def attitude(self) -> tuple[F64, F64]:
        """Roll and pitch (rad) the airframe holds to produce its horizontal acceleration.

        Aircraft convention (frame-agnostic): roll positive right wing down, pitch positive
        nose up; so accelerating forward pitches nose down (negative pitch).
        """
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        a = self.acc
        a_fwd = c * a[:, 0] + s * a[:, 1]
        a_left = -s * a[:, 0] + c * a[:, 1]
        g = GRAVITY + a[:, 2]
        return np.arctan2(-a_left, g), np.arctan2(-a_fwd, g)


def floor_heights(points: ArrayLike, scene: SimScene) -> F64:
    """Floor height (ground or platform top) under each row of ``points``.

    Rows of ``(x, y, z)`` count a platform only at or above its top; rows of ``(x, y)`` give
    the floor seen from above (the highest platform top), where spawn points are placed.
    """
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"floor_heights needs (N, 2) or (N, 3) rows, got shape {a.shape}")
    if a.shape[1] == 2:
        a = np.column_stack([a, np.full(a.shape[0], np.inf)])
    p = np.ascontiguousarray(a)
    out = np.empty(p.shape[0])
    _floors(p, scene.lo, scene.hi, scene.is_floor, scene.ground_z, out)
    return out
