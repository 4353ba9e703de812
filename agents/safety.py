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
4. **Braking near obstacles** (ours, not the paper's): every obstacle is a half-space
   constraint on the velocity along its *normal*, the direction to its nearest point. The
   planar-scan returns and the forward depth-camera points (:func:`depth_obstacle_points`,
   which add what the scan plane misses: the full-loop demo flew the learned policy into a
   0.8 m debris box whose top sat 0.2 m below the scan) are reduced to the nearest point of
   each surface (:meth:`SafetyLayer.obstacles`: a return is dropped when a nearer one lies
   close by and it lies beyond that one's tangent plane, so a wall is one constraint along
   its normal, not dozens of oblique ones that would stop a UAV sliding along it, and a
   doorway's two jambs are two). The closing speed toward each is
   capped at the speed from which the UAV still stops before ``stop_range`` (the airframe
   radius plus ``stop_margin``): ``braking_distance(v) = v * response_s + v^2 / (2 decel)``
   (see :class:`SafetyConfig` for the measured figures). Only the closing component is
   removed: the rest of the command is kept, so the UAV slides along a wall and keeps its
   line through a doorway instead of stopping at it. Set ``braking`` off to fly the paper's
   rules alone.
5. **Ledge rule**: no descent while the floor under the airframe is not one level, i.e.
   while part of the footprint still sees the raised ledge (downward depth samples differ
   by more than ``ledge_step``), or while the nearest surface below is closer than
   ``min_floor_clearance``. The UAV clears the ledge completely before it descends.
   :func:`floor_footprint` gives those samples from the downward image, tilt-compensated.
6. **Emergency back-off** (the paper's rule, along the obstacle normal): an obstacle nearer
   than ``emergency_range`` (the radius plus ``emergency_margin``) gets no closing speed at
   all and adds a back-off of up to ``emergency_speed`` (0.2 m/s) along the horizontal
   repulsive sum of the too-close obstacles, each weighted by how far inside the range it
   is; the yaw rate is zeroed. The rest of the command is kept: in a gap the two sides'
   push-outs cancel and the UAV goes on through it, where the paper's rule (replace the
   whole command with a 0.2 m/s back-off from the nearest return, at 0.6 m) turned it
   sideways in every gap under 1.2 m, which the graph (0.4 m clearance) accepts.

Every command reports which rules changed it (:attr:`Command.overrides`), for the
onboard log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from coopsar.guidance_io import SCAN_SECTORS, ActionScale, scale_action


@dataclass(frozen=True)
class SafetyConfig:
    """Deployment limits.

    The obstacle ranges are not free numbers: they follow from the airframe's ``radius`` and
    its braking distance ``v * response_s + v^2 / (2 decel)``. Open loop, the vehicle stops
    0.372 s x its speed after a zero command (measured on :class:`sim.dynamics.Quadrotor`,
    whose second-order velocity loop stops in a distance proportional to the speed; ``coopsar
    bench gaps`` prints it), plus one 15 Hz control tick (0.067 s) and the age of a 10 Hz
    sensor frame (up to 0.1 s): about 0.5 s. The brake is a feedback loop, though: the
    velocity lags a cap that falls as the obstacle nears, and a cap drawn for that 0.5 s
    let the simulated vehicle, flown at a wall at 1 m/s with a two-tick-old scan, hit it
    (0.8 s: 4 cm past the stop range; 1.0 s: it stops at the stop range from 1 and 0.6 m/s,
    as tests/agents/test_bench_gaps.py checks). So ``response_s`` is twice the open-loop
    figure, 1.0 s.
    ``decel`` is PX4's horizontal acceleration limit (MPC_ACC_HOR, 3 m/s^2), the quadratic
    term a real airframe adds when its deceleration saturates. ``stop_margin`` and
    ``emergency_margin`` are a few scan-noise widths (1 cm) beyond the radius, small enough
    that a door of ``2 * radius + 0.25`` m leaves 6 cm either side of a centred UAV before
    any closing speed is refused.

    Attributes:
        max_speed: horizontal speed limit, m/s (the paper's 1 m/s).
        yaw_rate_max: yaw rate at a normalised ``omega = 1``, rad/s.
        vz_max: vertical speed limit, m/s (the paper's 0.3 m/s).
        slow_radius: goal distance below which forward speed is reduced, metres.
        arrive_radius: goal distance inside which the UAV holds, metres (the 20 cm stop).
        radius: the airframe's collision radius, metres (the scenario's UAV radius).
        stop_margin: the closing speed toward an obstacle falls to zero at
            ``radius + stop_margin`` (:attr:`stop_range`), metres.
        emergency_margin: an obstacle nearer than ``radius + emergency_margin``
            (:attr:`emergency_range`) triggers the emergency back-off, metres.
        emergency_speed: speed of the emergency back-off, m/s (the paper's 0.2).
        response_s: seconds of travel at the current speed before the vehicle stops (see above).
        decel: deceleration limit, m/s^2.
        braking: cap closing speeds toward obstacles (rule 4); off: the paper's rules alone.
        cluster_radius, cluster_fraction, plane_tolerance: when one return belongs to the
            same surface as a nearer one and is no constraint of its own (see
            :meth:`SafetyLayer.obstacles`): metres, a fraction of the range, metres.
        ledge_step: floor-height spread under the footprint that counts as a ledge, metres.
        min_floor_clearance: descent is blocked when the surface below is closer, metres.
    """

    max_speed: float = 1.0
    yaw_rate_max: float = 1.0
    vz_max: float = 0.3
    slow_radius: float = 1.0
    arrive_radius: float = 0.2
    radius: float = 0.4
    stop_margin: float = 0.06
    emergency_margin: float = 0.03
    emergency_speed: float = 0.2
    response_s: float = 1.0
    decel: float = 3.0
    braking: bool = True
    cluster_radius: float = 0.2
    cluster_fraction: float = 0.5
    plane_tolerance: float = 0.03
    ledge_step: float = 0.25
    min_floor_clearance: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.arrive_radius < self.slow_radius:
            raise ValueError(f"need 0 < arrive_radius ({self.arrive_radius}) < slow_radius ({self.slow_radius})")
        for name in ("max_speed", "yaw_rate_max", "vz_max", "radius", "emergency_speed", "decel"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("emergency_margin", "response_s", "cluster_radius", "cluster_fraction", "plane_tolerance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.stop_margin >= self.emergency_margin:
            raise ValueError(
                f"stop_margin ({self.stop_margin}) must be >= emergency_margin ({self.emergency_margin}): "
                "the brake must stop the UAV before the emergency back-off fires"
            )

    @property
    def stop_range(self) -> float:
        """Obstacle range at which the closing speed reaches zero, metres."""
        return self.radius + self.stop_margin

    @property
    def emergency_range(self) -> float:
        """Obstacle range under which the emergency back-off fires, metres."""
        return self.radius + self.emergency_margin

    @property
    def brake_range(self) -> float:
        """Obstacle range inside which closing speed is capped (0 with braking off), metres."""
        return self.stop_range + self.braking_distance(self.max_speed) if self.braking else 0.0

    def braking_distance(self, speed: float) -> float:
        """Distance the UAV travels after deciding to stop from ``speed`` m/s, metres."""
        v = abs(speed)
        return v * self.response_s + v * v / (2.0 * self.decel)

    def stopping_speed(self, distance: ArrayLike) -> np.ndarray:
        """The speed from which the UAV stops within ``distance`` metres (0 for none): the
        inverse of :meth:`braking_distance`."""
        d = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
        t, a = self.response_s, self.decel
        return a * (np.sqrt(t * t + 2.0 * d / a) - t)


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
    """Turns a normalised policy action into a safe physical command (see module docstring).

    Attributes:
        base_config: the limits as configured.
        config: the limits in force: ``base_config`` with ``response_s`` raised by the
            current control lag (:meth:`set_lag`), so every braking rule, the brake range
            and the depth points it reads account for commands that arrive late.
        lag_s: that lag, seconds.
    """

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.base_config = config or SafetyConfig()
        self.config = self.base_config
        self.lag_s = 0.0

    def set_lag(self, lag_s: float) -> None:
        """Brake for commands that may come ``lag_s`` seconds later than the control rate says.

        A command is flown until the next one: when the loop's ticks come late (a starved
        CPU), the vehicle travels ``v * lag`` more before any correction, which the measured
        ``response_s`` does not contain. The loop passes its recent tick lateness, capped at
        the age after which the autopilot stream hovers anyway. 0 restores the base limits.

        Raises:
            ValueError: a negative or non-finite lag.
        """
        if not (math.isfinite(lag_s) and lag_s >= 0.0):
            raise ValueError(f"lag_s must be finite and >= 0 s, got {lag_s}")
        if lag_s != self.lag_s:
            self.lag_s = lag_s
            base = self.base_config
            self.config = replace(base, response_s=base.response_s + lag_s) if lag_s > 0.0 else base

    def apply(
        self,
        action_norm: ArrayLike,
        scan_m: ArrayLike,
        goal_distance_m: float,
        floor_ranges_m: ArrayLike | None = None,
        obstacle_points: ArrayLike | None = None,
        climb_cap: float | None = None,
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
            climb_cap: the fastest climb allowed, m/s (>= 0; see :meth:`avoid`); ``None``: ``vz_max``.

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

        v, avoided = self.avoid(np.array([vx, vy, vz]), scan, obstacle_points, climb_cap)
        vx, vy, vz = (float(c) for c in v)
        overrides += avoided
        if "emergency" in avoided:
            yaw_rate = 0.0

        if vz < 0.0 and floor_ranges_m is not None and self.descent_blocked(floor_ranges_m):
            vz = 0.0
            overrides.append("ledge")

        return Command(float(vx), float(vy), float(vz), float(yaw_rate), tuple(overrides))

    def avoid(
        self, velocity: ArrayLike, scan_m: ArrayLike, points: ArrayLike | None = None, climb_cap: float | None = None
    ) -> tuple[np.ndarray, list[str]]:
        """Rules 4 and 6 on a body-frame (FLU) ``(3,)`` velocity: brake, then the emergency back-off.

        Used by :meth:`apply` and by the loop's node tracker, so both fly the same rules.
        ``climb_cap`` (m/s, >= 0) is a ceiling the caller knows of and no sensor sees (the
        loop's: the graph edge's height, :func:`agents.loop.phases.fly.edge_climb_cap`): the
        climb is cut to it first, and the brake's projections, which lift the velocity off a
        low box ahead, keep to it too, so they slow the UAV instead of climbing past it.

        Returns:
            ``(velocity, overrides)``, ``overrides`` naming the rules that changed it
            (``"edge_climb"``, ``"brake"``, ``"emergency"``). The caller zeroes the yaw rate
            on ``"emergency"``.
        """
        cfg = self.config
        v = np.asarray(velocity, dtype=np.float64).copy()
        units, ranges = self.obstacles(np.asarray(scan_m, dtype=np.float64), points)
        out: list[str] = []
        if climb_cap is not None and v[2] > climb_cap:
            v[2] = max(0.0, climb_cap)
            out.append("edge_climb")
        v, braked = self._limit(v, units, ranges, climb_cap)
        if braked:
            out.append("brake")
        close = ranges < cfg.emergency_range
        if np.any(close):
            depth = cfg.emergency_range - ranges[close]
            away = -(depth[:, None] * units[close, :2]).sum(axis=0) / depth.sum()
            v[:2] += cfg.emergency_speed * away
            speed = float(np.hypot(v[0], v[1]))
            if speed > cfg.max_speed:
                v[:2] *= cfg.max_speed / speed
            out.append("emergency")
        return v, out

    def limit_closing_velocity(
        self, velocity: ArrayLike, scan_m: ArrayLike, points: ArrayLike | None = None
    ) -> tuple[np.ndarray, bool]:
        """Rule 4 alone on a body-frame ``(3,)`` velocity: ``(velocity, braked)`` (see :meth:`avoid`)."""
        units, ranges = self.obstacles(np.asarray(scan_m, dtype=np.float64), points)
        return self._limit(np.asarray(velocity, dtype=np.float64).copy(), units, ranges, None)

    def _limit(
        self, v: np.ndarray, units: np.ndarray, ranges: np.ndarray, climb_cap: float | None
    ) -> tuple[np.ndarray, bool]:
        """Cap the closing speed toward every obstacle at :meth:`SafetyConfig.stopping_speed`.

        Each obstacle inside ``brake_range`` is a half-space constraint on the velocity;
        alternating projections onto them, nearest first, remove only the closing components
        (``|v_z| <= vz_max`` is one more pair of half-spaces, so sliding over a low box
        stays within it, and ``v_z <= climb_cap`` tightens the upper one), and a final
        uniform shrink covers the cases where a few passes do not converge. An obstacle
        inside ``emergency_range`` allows no closing at all.
        """
        cfg = self.config
        if not cfg.braking:
            units, ranges = units[ranges < cfg.emergency_range], ranges[ranges < cfg.emergency_range]
        if ranges.size == 0 or not np.any(v):
            return v, False
        caps = np.where(ranges < cfg.emergency_range, 0.0, cfg.stopping_speed(ranges - cfg.stop_range))
        units = np.vstack([units, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
        up = max(cfg.vz_max, v[2]) if climb_cap is None else min(max(cfg.vz_max, v[2]), max(0.0, climb_cap))
        caps = np.concatenate([caps, [up, max(cfg.vz_max, -v[2])]])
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
            v *= float(np.min(np.where(caps[over] > 0.0, caps[over] / closing[over], 0.0)))
        v[2] = min(max(v[2], -caps[-1]), caps[-2])  # projection round-off must not break |v_z| <= vz_max
        return v, braked

    def obstacles(self, scan: np.ndarray, points: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Normals ``(K, 3)`` (unit body-frame directions to each surface's nearest point) and
        ranges ``(K,)`` of the obstacles inside the brake (or, braking off, emergency) range, nearest first.

        Scan returns (horizontal) and depth points (3-D) are pooled. A return ``p_i`` is dropped
        when a nearer one ``p_j`` lies on the same surface: within ``max(cluster_radius,
        cluster_fraction * |p_i|)`` of it (neighbouring returns on a wall seen at a grazing
        angle are far apart) and not in front of ``p_j``'s tangent plane (``(p_i - p_j) . u_j
        > -plane_tolerance``; whatever lies beyond that plane is at least as far as the plane,
        which ``p_j``'s constraint already guards). Along a wall each return has such a nearer
        neighbour toward the foot of the perpendicular, so only the foot survives and the wall
        constrains the velocity along its normal alone; the two jambs of a doorway, the two
        walls of an aisle or an inner corner stay separate constraints.
        """
        cfg = self.config
        reach = cfg.brake_range if cfg.braking else cfg.emergency_range
        if scan.shape != (SCAN_SECTORS,):
            raise ValueError(f"scan_m must have shape ({SCAN_SECTORS},), got {scan.shape}")
        sectors = np.flatnonzero(np.isfinite(scan) & (scan < reach) & (scan > 1e-6))
        bearings = math.pi * sectors / 36.0
        units = [np.stack([np.cos(bearings), np.sin(bearings), np.zeros_like(bearings)], axis=1)]
        ranges = [scan[sectors]]
        if points is not None:
            p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
            d = np.linalg.norm(p, axis=1)
            keep = np.isfinite(d) & (d < reach) & (d > 1e-6)
            units.append(p[keep] / d[keep, None])
            ranges.append(d[keep])
        u, r = np.concatenate(units), np.concatenate(ranges)
        order = np.argsort(r, kind="stable")
        u, r = u[order], r[order]
        if len(r) > 1 and cfg.cluster_radius > 0.0:
            p = u * r[:, None]
            gap = p[:, None, :] - p[None, :, :]  # [i, j] = p_i - p_j
            near = np.linalg.norm(gap, axis=-1) < np.maximum(cfg.cluster_radius, cfg.cluster_fraction * r)[:, None]
            beyond = np.einsum("ijk,jk->ij", gap, u) > -cfg.plane_tolerance
            nearer = np.tri(len(r), k=-1, dtype=bool)  # j before i: nearer, or as near and listed first
            keep = ~np.any(near & beyond & nearer, axis=1)
            u, r = u[keep], r[keep]
        return u, r

    def descent_blocked(self, floor_ranges_m: ArrayLike) -> bool:
        """Rule 5: True while descending is unsafe: the footprint straddles a ledge or the floor is close."""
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


def floor_footprint(
    down_depth_m: ArrayLike,
    radius: float = 0.5,
    hfov_deg: float = 87.0,
    vfov_deg: float = 58.0,
    attitude: tuple[float, float] | None = None,
) -> np.ndarray:
    """Floor heights under the airframe only, for the ledge rule (:meth:`SafetyLayer.descent_blocked`).

    The downward camera's 87 x 58 degree view covers metres of floor at cruise height; a
    platform edge that far to the side must not stop a descent over open floor. The window
    kept is where rays meet the floor within ``radius`` metres of the nadir, reduced to the
    medians of a 3 x 3 grid of cells: a stereo camera's flying pixels and holes must not
    read as a ledge (raw pixel spread is always over the 0.25 m ledge step).

    With ``attitude`` each pixel's z-depth becomes its height along the world vertical and
    the window is centred on the nadir: z-depths of a flat floor seen from a tilted camera
    differ across the window (0.25 m at 20 degrees, a hard brake, where the cells' medians
    then read as a ledge over open floor).

    Args:
        down_depth_m: ``(H, W)`` downward z-depths, metres (``nan``/``inf`` invalid); image
            convention of :mod:`agents.altitude.patches` (columns body forward, rows body right).
        radius: footprint radius on the floor, metres.
        hfov_deg, vfov_deg: the downward camera's field of view (D455: 87 x 58 degrees).
        attitude: ``(roll, pitch)``, rad (roll positive right wing down, pitch positive nose
            up); ``None``: a level camera.

    Returns:
        Up to 9 cell medians; none when nothing valid is seen (closer than the camera's
        minimum range: the ledge rule then forbids descending).
    """
    d = np.asarray(down_depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"down_depth_m must be an (H, W) image, got shape {d.shape}")
    rows, cols = d.shape
    fx = (cols / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    fy = (rows / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    c0, r0 = cols // 2, rows // 2
    if attitude is not None:
        roll, pitch = float(attitude[0]), float(attitude[1])
        if not (math.isfinite(roll) and math.isfinite(pitch)):
            raise ValueError(f"attitude must be finite, got {attitude}")
        # World down in the camera frame (body forward, right, down), as agents.altitude.patches has it.
        down = (-math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch))
        x = (np.arange(cols) + 0.5 - cols / 2.0) / fx
        y = (np.arange(rows) + 0.5 - rows / 2.0) / fy
        d = d * (down[0] * x[None, :] + down[1] * y[:, None] + down[2])
        if down[2] > 1e-3:
            c0 = min(max(round(cols / 2.0 + fx * down[0] / down[2]), 0), cols - 1)
            r0 = min(max(round(rows / 2.0 + fy * down[1] / down[2]), 0), rows - 1)
    finite = d[np.isfinite(d)]
    if not finite.size:
        return np.zeros(0)
    h = max(float(np.median(finite)), 0.05)
    tan_r = radius / h
    half_c = max(1, round(fx * tan_r))
    half_r = max(1, round(fy * tan_r))
    window = d[max(0, r0 - half_r) : r0 + half_r, max(0, c0 - half_c) : c0 + half_c]
    meds = []
    for rows_i in np.array_split(np.arange(window.shape[0]), 3):
        for cols_i in np.array_split(np.arange(window.shape[1]), 3):
            cell = window[np.ix_(rows_i, cols_i)]
            ok = cell[np.isfinite(cell)]
            if ok.size >= max(3, 0.3 * cell.size):
                meds.append(float(np.median(ok)))
    return np.array(meds)
