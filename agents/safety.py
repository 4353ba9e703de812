"""The deployment layer between the guidance policy and the autopilot (the paper's sim-to-real lessons).

The policy outputs a normalised ``[v_x, omega, v_z]`` in [-1, 1]^3. Before it reaches the
flight controller, :class:`SafetyLayer` applies, in order:

1. **Scaling** to m/s and rad/s with :func:`coopsar.guidance_io.scale_action`, capped at
   ``max_speed`` (1 m/s, the paper's limit).
2. **Vertical limit**: ``|v_z| <= vz_max`` (0.3 m/s; the paper's fix for vertical
   oscillation when the policy drove ``v_z`` directly).
3. **Slow-down near the target**: the forward speed is capped at
   ``max_speed * (d - arrive_radius) / (slow_radius - arrive_radius)`` inside
   ``slow_radius`` and at zero inside ``arrive_radius`` (20 cm), so the UAV comes to rest
   within 20 cm of the goal instead of overshooting it on momentum.
4. **Braking near obstacles** (ours, not the paper's): the velocity component toward any
   planar-scan return, or forward depth-camera point, closer than ``brake_range`` is capped at
   ``max_speed * (r - emergency_range) / (brake_range - emergency_range)``; the part of the
   command along the obstacle is removed and the rest kept, so the UAV slides along a
   wall instead of flying into it. The emergency back-off alone (0.2 m/s, triggered 0.2 m
   before the 0.4 m collision radius) cannot stop a vehicle arriving at policy speed: the
   full-loop demo showed the learned policy turning a corner at 0.8 m/s with the obstacle
   0.75 m away and stopping 0.39 m from it. The depth points (:func:`depth_obstacle_points`)
   add what the scan plane misses: the same demo flew the learned policy into a 0.8 m debris
   box whose top sat 0.2 m below the scan. Set ``brake_range`` to 0 to fly the paper's
   rules alone.
5. **Ledge rule**: no descent while the floor under the airframe is not one level, i.e.
   while part of the footprint still sees the raised ledge (downward depth samples differ
   by more than ``ledge_step``), or while the nearest surface below is closer than
   ``min_floor_clearance``. The UAV clears the ledge completely before it descends.
6. **Emergency avoidance**: when the planar scan reads under ``emergency_range`` (0.6 m),
   the horizontal command is overridden with ``v_x = -0.2 cos(pi s/36)``,
   ``v_y = -0.2 sin(pi s/36)`` where ``s`` (0..71) is the sector of the closest return, and
   the yaw rate is zeroed: the UAV backs straight away from the obstacle.

Every command reports which rules changed it (:attr:`Command.overrides`), for the
onboard log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from coopsar.guidance_io import SCAN_SECTORS, ActionScale, scale_action


@dataclass(frozen=True)
class SafetyConfig:
    """Deployment limits.

    Attributes:
        max_speed: horizontal speed limit, m/s (the paper's 1 m/s).
        yaw_rate_max: yaw rate at a normalised ``omega = 1``, rad/s.
        vz_max: vertical speed limit, m/s (the paper's 0.3 m/s).
        slow_radius: goal distance below which forward speed is reduced, metres.
        arrive_radius: goal distance inside which the UAV holds, metres (the 20 cm stop).
        emergency_range: planar-scan range that triggers emergency avoidance, metres.
        emergency_speed: speed of the emergency back-off, m/s (the paper's 0.2).
        brake_range: range inside which the closing speed toward a planar-scan return or a
            depth point is capped, metres (0: off).
        ledge_step: floor-height spread under the footprint that counts as a ledge, metres.
        min_floor_clearance: descent is blocked when the surface below is closer, metres.
    """

    max_speed: float = 1.0
    yaw_rate_max: float = 1.0
    vz_max: float = 0.3
    slow_radius: float = 1.0
    arrive_radius: float = 0.2
    emergency_range: float = 0.6
    emergency_speed: float = 0.2
    brake_range: float = 1.2
    ledge_step: float = 0.25
    min_floor_clearance: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.arrive_radius < self.slow_radius:
            raise ValueError(f"need 0 < arrive_radius ({self.arrive_radius}) < slow_radius ({self.slow_radius})")
        for name in ("max_speed", "yaw_rate_max", "vz_max", "emergency_range", "emergency_speed"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.brake_range != 0.0 and not self.brake_range > self.emergency_range:
            raise ValueError(
                f"brake_range ({self.brake_range}) must be 0 (off) or above emergency_range ({self.emergency_range})"
            )


@dataclass(frozen=True)
class Command:
    """A body-frame (FLU) velocity command for the autopilot.

    Attributes:
        v_forward: m/s along the nose; v_left: m/s to the left; v_z: m/s up; yaw_rate: rad/s CCW.
        overrides: names of the rules that changed the policy's command
            (``"slow_down"``, ``"arrived"``, ``"vz_limit"``, ``"brake"``, ``"ledge"``, ``"emergency"``).
    """

    v_forward: float
    v_left: float
    v_z: float
    yaw_rate: float
    overrides: tuple[str, ...] = ()


class SafetyLayer:
    """Turns a normalised policy action into a safe physical command (see module docstring)."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()

    def apply(
        self,
        action_norm: ArrayLike,
        scan_m: ArrayLike,
        goal_distance_m: float,
        floor_ranges_m: ArrayLike | None = None,
        obstacle_points: ArrayLike | None = None,
    ) -> Command:
        """Apply every rule to one action.

        Args:
            action_norm: ``[v_x, omega, v_z]``, normalised (clipped to [-1, 1]).
            scan_m: ``(72,)`` planar scan, min range per 5-degree sector in metres
                (``inf``/``nan`` = no return).
            goal_distance_m: horizontal distance to the current goal, metres.
            floor_ranges_m: downward depth samples across the footprint, metres (e.g. the
                altitude filter's five image areas); ``None`` disables the ledge rule.
            obstacle_points: ``(K, 3)`` body-frame (FLU) surface points from the forward
                depth camera (:func:`depth_obstacle_points`), for the braking rule: they
                cover what the planar scan cannot see, such as a low box under the scan
                plane. ``None``: the scan alone.

        Raises:
            ValueError: on a wrongly shaped action or scan, or a negative goal distance.
        """
        cfg = self.config
        a = np.asarray(action_norm, dtype=np.float64)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action_norm must be 3 finite values, got shape {a.shape}")
        scan = np.asarray(scan_m, dtype=np.float64)
        if scan.shape != (SCAN_SECTORS,):
            raise ValueError(f"scan_m must have shape ({SCAN_SECTORS},), got {scan.shape}")
        if not goal_distance_m >= 0.0:
            raise ValueError(f"goal_distance_m must be >= 0, got {goal_distance_m}")
        overrides: list[str] = []

        vx, yaw_rate, vz = scale_action(a, ActionScale(v_x=cfg.max_speed, yaw_rate=cfg.yaw_rate_max, v_z=1.0))
        vx = float(np.clip(vx, -cfg.max_speed, cfg.max_speed))
        vy = 0.0
        if abs(vz) > cfg.vz_max:
            vz = math.copysign(cfg.vz_max, vz)
            overrides.append("vz_limit")

        if goal_distance_m <= cfg.arrive_radius:
            if vx != 0.0 or yaw_rate != 0.0:
                overrides.append("arrived")
            vx, yaw_rate = 0.0, 0.0
        elif goal_distance_m < cfg.slow_radius:
            frac = (goal_distance_m - cfg.arrive_radius) / (cfg.slow_radius - cfg.arrive_radius)
            cap = cfg.max_speed * frac
            if abs(vx) > cap:
                vx = math.copysign(cap, vx)
                overrides.append("slow_down")

        vx, vy, vz = self._brake(vx, vy, vz, scan, obstacle_points, overrides)

        if vz < 0.0 and floor_ranges_m is not None and self._over_ledge(floor_ranges_m):
            vz = 0.0
            overrides.append("ledge")

        finite = np.where(np.isfinite(scan), scan, np.inf)
        s = int(np.argmin(finite))
        if finite[s] < cfg.emergency_range:
            vx = -cfg.emergency_speed * math.cos(math.pi * s / 36.0)
            vy = -cfg.emergency_speed * math.sin(math.pi * s / 36.0)
            yaw_rate = 0.0
            overrides.append("emergency")

        return Command(float(vx), float(vy), float(vz), float(yaw_rate), tuple(overrides))

    def _brake(
        self,
        vx: float,
        vy: float,
        vz: float,
        scan: np.ndarray,
        points: ArrayLike | None,
        overrides: list[str],
    ) -> tuple[float, float, float]:
        v, braked = self.limit_closing_velocity(np.array([vx, vy, vz]), scan, points)
        if braked:
            overrides.append("brake")
        return float(v[0]), float(v[1]), float(v[2])

    def limit_closing_velocity(
        self, velocity: ArrayLike, scan_m: ArrayLike, points: ArrayLike | None = None
    ) -> tuple[np.ndarray, bool]:
        """Rule 4: cap the closing speed of a body-frame ``(3,)`` velocity toward every near obstacle.

        Obstacles are the planar-scan returns (horizontal directions) and the optional
        ``(K, 3)`` body-frame ``points``. Each one inside ``brake_range`` is a half-space
        constraint on the velocity (closing speed at most the cap); alternating projections
        onto them, nearest first, keep the part of the command that runs along the
        obstacles (``|v_z| <= vz_max`` is one more pair of half-spaces), and a final
        uniform shrink covers the cases where a few passes do not converge. Used by the
        loop's node tracker too.

        Returns:
            ``(velocity, braked)``.
        """
        cfg = self.config
        v = np.asarray(velocity, dtype=np.float64).copy()
        if cfg.brake_range <= 0.0 or not np.any(v):
            return v, False
        units, ranges = self._near_obstacles(np.asarray(scan_m, dtype=np.float64), points)
        if ranges.size == 0:
            return v, False
        caps = cfg.max_speed * np.maximum(0.0, ranges - cfg.emergency_range) / (cfg.brake_range - cfg.emergency_range)
        # Rule 2 joins as two more half-spaces, so sliding over a low box stays within vz_max.
        units = np.vstack([units, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
        caps = np.concatenate([caps, [max(cfg.vz_max, v[2]), max(cfg.vz_max, -v[2])]])
        braked = False
        for _ in range(30):
            changed = False
            for u, cap in zip(units, caps, strict=True):
                excess = float(v @ u) - cap
                if excess > 1e-9:
                    v -= excess * u
                    changed = braked = True
            if not changed:
                break
        closing = units @ v
        over = closing > caps + 1e-6
        if np.any(over):
            v *= float(np.min(caps[over] / closing[over]))
        return v, braked

    def _near_obstacles(self, scan: np.ndarray, points: ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions ``(K, 3)`` and ranges ``(K,)`` of the obstacles inside ``brake_range``, nearest first."""
        rng = self.config.brake_range
        sectors = np.flatnonzero(np.isfinite(scan) & (scan < rng))
        bearings = math.pi * sectors / 36.0
        units = [np.stack([np.cos(bearings), np.sin(bearings), np.zeros_like(bearings)], axis=1)]
        ranges = [scan[sectors]]
        if points is not None:
            p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
            d = np.linalg.norm(p, axis=1)
            keep = np.isfinite(d) & (d < rng) & (d > 1e-6)
            units.append(p[keep] / d[keep, None])
            ranges.append(d[keep])
        u, r = np.concatenate(units), np.concatenate(ranges)
        order = np.argsort(r)
        return u[order], r[order]

    def _over_ledge(self, floor_ranges_m: ArrayLike) -> bool:
        """True while descending is unsafe: the footprint straddles a ledge or the floor is close."""
        r = np.asarray(floor_ranges_m, dtype=np.float64).ravel()
        r = r[np.isfinite(r)]
        if r.size == 0:
            return True
        return bool(r.max() - r.min() > self.config.ledge_step or r.min() < self.config.min_floor_clearance)


def depth_obstacle_points(
    depth_m: ArrayLike,
    hfov_deg: float = 87.0,
    vfov_deg: float = 58.0,
    cells: tuple[int, int] = (6, 8),
    max_range: float = math.inf,
) -> np.ndarray:
    """Body-frame (FLU) points of a level forward depth image, the nearest per image cell.

    Args:
        depth_m: ``(H, W)`` z-depth along the optical axis, metres (``nan`` invalid,
            ``inf`` nothing in range), as the RealSense SDK gives it.
        hfov_deg, vfov_deg: the camera's field of view (D455 depth: 87 x 58 degrees).
        cells: the image is split into this grid of cells (rows, columns) and each keeps its
            nearest valid point, so a wall costs a few dozen constraints, not thousands.
        max_range: pixels deeper than this are dropped first (a point's range is at least
            its depth); in open space nothing is left and the image costs one comparison.

    Returns:
        ``(K, 3)`` points, at most one per cell.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth_m must be an (H, W) image, got shape {d.shape}")
    valid = np.isfinite(d) & (d < max_range)
    if not valid.any():
        return np.zeros((0, 3))
    h, w = d.shape
    fx = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    fy = (h / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    cols = (np.arange(w) + 0.5 - w / 2.0) / fx
    rows = (np.arange(h) + 0.5 - h / 2.0) / fy
    out = []
    for r_idx in np.array_split(np.arange(h), min(cells[0], h)):
        for c_idx in np.array_split(np.arange(w), min(cells[1], w)):
            cell = np.where(valid[np.ix_(r_idx, c_idx)], d[np.ix_(r_idx, c_idx)], np.inf)
            k = int(np.argmin(cell))
            z = float(cell.flat[k])
            if not math.isfinite(z):
                continue
            r, c = r_idx[k // len(c_idx)], c_idx[k % len(c_idx)]
            out.append((z, -cols[c] * z, -rows[r] * z))
    return np.array(out, dtype=np.float64).reshape(-1, 3)
