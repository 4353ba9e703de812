"""Evaluation flights for the altitude filter: multi-level routes flown by the simulated airframe.

A flight plan is a list of legs (target point, speed, hover time, label). The flights are
flown by :class:`sim.dynamics.Quadrotor` (PX4-like velocity loop: underdamped, with
acceleration limits) under a simple waypoint follower, so the attitude the camera tilts
with and the velocity the IMU reports are those of a real velocity-controlled airframe.
A slow random disturbance (gusts, prop wash, imperfect control) is added to the commands.

The sapience plans cover what the issue asks for: take-off and landing on the home floor
(the camera is blind below its minimum depth there), a long pass through the feature-poor
corridor (where SLAM z drifts), climbs and descents over flat floor at up to 1 m/s, the
platform transitions of the building (onto and off the 1 m raised floor, crossed slowly
at 0.2-0.3 m/s and quickly at 0.8-1 m/s, level and while climbing), and the return to the
take-off floor. UAV 1 takes off from the ground floor, UAV 2 from the platform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsar.frames import world_to_body
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from sim.dynamics import Quadrotor, QuadrotorParams
from sim.scene import SimScene

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Leg:
    """Fly straight to ``target`` at up to ``speed`` (m/s), then hover ``hover`` seconds."""

    target: tuple[float, float, float]
    speed: float
    hover: float = 0.0
    label: str = "cruise"


@dataclass(frozen=True)
class FlightPlan:
    """One flight: the vehicle starts landed at ``start`` and flies ``legs`` in order."""

    uav: str
    start: tuple[float, float, float]
    start_yaw: float
    home_floor_z: float
    legs: tuple[Leg, ...]


@dataclass(frozen=True)
class FollowerParams:
    """Waypoint follower and disturbance settings.

    Attributes:
        dt: control and sample period, s (the depth camera's 30 Hz frame period).
        arrive_radius: a leg is reached within this distance, m ...
        arrive_speed: ... at a speed below this, m/s (no carrying momentum into the next leg).
        brake_accel: deceleration the approach speed profile assumes, m/s^2.
        position_gain: speed per metre of remaining distance near the target, 1/s.
        yaw_gain: yaw-rate command per radian of heading error, 1/s.
        yaw_rate_max: yaw-rate command limit, rad/s.
        turn_first: horizontal motion waits while the heading error exceeds this, rad.
        gust_std_xy: standard deviation of the horizontal velocity disturbance, m/s.
        gust_std_z: standard deviation of the vertical velocity disturbance, m/s.
        gust_tau: correlation time of the disturbance, s.
        max_time: a flight still airborne after this is an error, s.
    """

    dt: float = 1.0 / 30.0
    arrive_radius: float = 0.06
    arrive_speed: float = 0.15
    brake_accel: float = 0.4
    position_gain: float = 1.0
    yaw_gain: float = 1.5
    yaw_rate_max: float = 1.0
    turn_first: float = 0.35
    gust_std_xy: float = 0.04
    gust_std_z: float = 0.03
    gust_tau: float = 1.0
    max_time: float = 600.0


@dataclass
class FlightTruth:
    """Ground truth of ``N`` flights sampled at the follower's period, padded to a common length.

    Attributes:
        t: ``(T,)`` sample times, s.
        pos: ``(N, T, 3)`` positions, m.
        vel: ``(N, T, 3)`` velocities, m/s.
        attitude: ``(N, T, 3)`` roll, pitch, yaw, rad.
        floor_z: ``(N, T)`` floor height under the vehicle, m.
        active: ``(N, T)`` True from take-off command to touchdown at the end.
        labels: ``(N, T)`` the label of the leg being flown.
        plans: the flown plans.
    """

    t: F64
    pos: F64
    vel: F64
    attitude: F64
    floor_z: F64
    active: NDArray[np.bool_]
    labels: NDArray[np.object_]
    plans: list[FlightPlan] = field(default_factory=list)


def _ledge_speed(rng: np.random.Generator, slow: bool) -> float:
    return float(rng.uniform(0.2, 0.3) if slow else rng.uniform(0.8, 1.0))


def _legs(
    graph: WaypointGraph,
    nodes: list[str | tuple[float, float, float]],
    rng: np.random.Generator,
    styles: dict[int, str],
) -> list[Leg]:
    """Legs through ``nodes`` (ids or points); ``styles[i]`` overrides leg ``i``'s speed class."""
    legs: list[Leg] = []
    for i, n in enumerate(nodes):
        target = tuple(float(v) for v in (graph.position(n) if isinstance(n, str) else n))
        style = styles.get(i, "cruise")
        if style == "ledge-slow":
            speed = _ledge_speed(rng, True)
        elif style == "ledge-fast":
            speed = _ledge_speed(rng, False)
        elif style == "vertical":
            speed = float(rng.uniform(0.6, 1.0))
        else:
            speed = float(rng.uniform(0.5, 1.0))
        hover = float(rng.uniform(0.0, 2.0)) if rng.random() < 0.4 else 0.0
        legs.append(Leg(target, speed, hover, style))  # type: ignore[arg-type]
    return legs


def sapience_plan(scenario: Scenario, graph: WaypointGraph, uav_index: int, rng: np.random.Generator) -> FlightPlan:
    """A seeded multi-level flight on the sapience building for UAV ``uav_index`` (0 or 1)."""
    uav = scenario.uavs[uav_index % len(scenario.uavs)]
    home = tuple(float(v) for v in uav.home.position)
    hx, hy, hz = home
    slow_first = bool(rng.random() < 0.5)
    a, b = ("ledge-slow", "ledge-fast") if slow_first else ("ledge-fast", "ledge-slow")
    c = "ledge-slow" if rng.random() < 0.5 else "ledge-fast"
    d = "ledge-slow" if rng.random() < 0.5 else "ledge-fast"
    climb_to = float(rng.uniform(1.7, 2.0))
    if uav.home_node == "H1" or uav_index % 2 == 0:
        t10 = graph.position("T10")
        t13 = graph.position("T13")
        nodes: list[str | tuple[float, float, float]] = [
            (hx, hy, hz + 1.0),
            "T1",
            "T2",
            "T3",
            "T4",
            "W1",
            "T5",
            "T10",
            (t10[0], t10[1], climb_to),
            "T10",
            "T9",
            "W2",
            "T11",
            "T12",
            "T13",
            (t13[0], t13[1], float(rng.uniform(1.5, 1.7))),
            "T13",
            "W2",
            "T8",
            "T7",
            "T11",
            "W2",
            "T9",
            "T5",
            "W1",
            "H1",
            (hx, hy, hz),
        ]
        styles = {0: "vertical", 8: "vertical", 9: "vertical", 12: a, 15: "vertical", 16: "vertical"}
        styles |= {17: b, 20: c, 21: d, 26: "land"}
    else:
        t10 = graph.position("T10")
        nodes = [
            (hx, hy, hz + 1.0),
            "T12",
            "T11",
            "W2",
            "T9",
            "T10",
            (t10[0], t10[1], climb_to),
            "T10",
            "T5",
            "W1",
            "T1",
            "T2",
            "T3",
            "T4",
            "W1",
            "T6",
            "T7",
            "W2",
            "T13",
            "T11",
            "W2",
            "T11",
            uav.home_node or "H2",
            (hx, hy, hz),
        ]
        styles = {0: "vertical", 3: a, 6: "vertical", 7: "vertical", 18: b, 20: c, 21: d, 23: "land"}
    legs = _legs(graph, nodes, rng, styles)
    legs[0] = Leg(legs[0].target, legs[0].speed, legs[0].hover, "takeoff")
    legs[-1] = Leg(legs[-1].target, float(rng.uniform(0.3, 0.5)), 0.0, "land")
    return FlightPlan(uav.id, home, float(uav.home.yaw), hz, tuple(legs))


def generic_plan(
    scenario: Scenario, graph: WaypointGraph, uav_index: int, rng: np.random.Generator, visits: int = 8
) -> FlightPlan:
    """A seeded tour of ``visits`` random graph nodes and back home, for any scenario."""
    uav = scenario.uavs[uav_index % len(scenario.uavs)]
    home = tuple(float(v) for v in uav.home.position)
    start = uav.home_node or graph.nearest(np.asarray(home) + np.array([0.0, 0.0, 1.0]))
    others = [n for n in graph.ids if n != start]
    route = [start]
    for n in rng.choice(others, size=min(visits, len(others)), replace=False):
        route += graph.path(route[-1], str(n))[1:]
    route += graph.path(route[-1], start)[1:]
    first = graph.position(start)
    nodes: list[str | tuple[float, float, float]] = [(home[0], home[1], float(first[2])), *route[1:]]
    nodes.append(home)
    legs = _legs(graph, nodes, rng, {})
    legs[0] = Leg(legs[0].target, float(rng.uniform(0.5, 1.0)), 0.0, "takeoff")
    legs[-1] = Leg(legs[-1].target, float(rng.uniform(0.3, 0.5)), 0.0, "land")
    return FlightPlan(uav.id, home, float(uav.home.yaw), home[2], tuple(legs))


def plans_for(
    scenario: Scenario, n_flights: int, rng: np.random.Generator, generic_visits: int = 8
) -> list[FlightPlan]:
    """``n_flights`` seeded plans, alternating the scenario's UAVs.

    The sapience building gets its hand-built multi-level routes; any other scenario a tour
    of ``generic_visits`` random graph nodes per flight.
    """
    graph = WaypointGraph(scenario)
    names = set(graph.ids)
    sapience = {"H1", "H2", "W1", "W2", "T1", "T4", "T5", "T10", "T11", "T13"} <= names
    out = []
    for i in range(n_flights):
        if sapience:
            out.append(sapience_plan(scenario, graph, i % 2, rng))
        else:
            out.append(generic_plan(scenario, graph, i % len(scenario.uavs), rng, generic_visits))
    return out


def _wrap(a: F64) -> F64:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def follow_command(fp: FollowerParams, lg: Leg, start: F64, target: F64, pos: F64, yaw: float) -> F64:
    """Body-frame velocity and yaw-rate command ``(4,)`` that flies the line ``start -> target``.

    Along the line the speed follows ``min(leg speed, sqrt(2 a d), k d)`` of the remaining
    distance ``d``; across it a proportional term pulls the vehicle back onto the line. The
    vehicle turns towards the target first (holding the line) when the heading is off by
    more than ``turn_first``. A landing leg descends at the leg speed, holding x, y.
    """
    if lg.label == "land":
        b = world_to_body(fp.position_gain * np.array([target[0] - pos[0], target[1] - pos[1], 0.0]), yaw)
        return np.array([b[0], b[1], -lg.speed, 0.0])
    seg = target - start
    length = float(np.linalg.norm(seg))
    u = seg / length if length > 1e-9 else np.zeros(3)
    rel = pos - start
    along = float(rel @ u)
    closest = start + u * min(max(along, 0.0), length)
    remaining = float(np.linalg.norm(target - pos))
    speed = min(lg.speed, math.sqrt(2.0 * fp.brake_accel * remaining), fp.position_gain * remaining)
    to_go = target - pos
    near = remaining <= 0.3
    v = to_go / max(remaining, 1e-9) * speed if near else u * speed + fp.position_gain * (closest - pos)
    yaw_err = 0.0
    if math.hypot(seg[0], seg[1]) > 0.3 and math.hypot(to_go[0], to_go[1]) > 0.3:
        yaw_err = float(_wrap(np.array(math.atan2(seg[1], seg[0]) - yaw)))
        if abs(yaw_err) > fp.turn_first:
            v = fp.position_gain * (closest - pos)
    rate = min(max(fp.yaw_gain * yaw_err, -fp.yaw_rate_max), fp.yaw_rate_max)
    b = world_to_body(v, yaw)
    return np.array([b[0], b[1], b[2], rate])


def fly(
    scenario: Scenario,
    plans: list[FlightPlan],
    rng: np.random.Generator,
    params: FollowerParams | None = None,
    airframe: QuadrotorParams | None = None,
) -> FlightTruth:
    """Fly every plan with the simulated airframe and record the ground truth.

    Raises:
        RuntimeError: a vehicle collided or did not finish within ``params.max_time``.
    """
    fp = params or FollowerParams()
    scene = SimScene.from_scenario(scenario)
    n = len(plans)
    quad = Quadrotor(n, scene, airframe)
    quad.reset(np.arange(n), np.array([p.start for p in plans]), np.array([p.start_yaw for p in plans]), landed=True)
    leg = np.zeros(n, dtype=int)
    leg_start = np.array([p.start for p in plans], dtype=np.float64)
    hover_left = np.full(n, -1.0)
    done = np.zeros(n, dtype=bool)
    gust = np.zeros((n, 3))
    gust_std = np.array([fp.gust_std_xy, fp.gust_std_xy, fp.gust_std_z])
    phi = math.exp(-fp.dt / fp.gust_tau)
    rows: dict[str, list] = {k: [] for k in ("pos", "vel", "att", "floor", "active", "label")}
    steps = 0
    while not done.all():
        if steps * fp.dt > fp.max_time:
            raise RuntimeError(f"flights {np.flatnonzero(~done).tolist()} did not finish within {fp.max_time} s")
        roll, pitch = quad.attitude()
        rows["pos"].append(quad.pos.copy())
        rows["vel"].append(quad.vel.copy())
        rows["att"].append(np.stack([roll, pitch, quad.yaw.copy()], axis=-1))
        rows["floor"].append(quad.floor_z())
        rows["active"].append(~done)
        rows["label"].append([plans[i].legs[min(leg[i], len(plans[i].legs) - 1)].label for i in range(n)])
        cmd = np.zeros((n, 4))
        gust = phi * gust + math.sqrt(1.0 - phi * phi) * gust_std * rng.standard_normal((n, 3))
        for i in range(n):
            if done[i]:
                continue
            lg = plans[i].legs[leg[i]]
            if lg.label == "land" and quad.landed[i] and leg[i] > 0:
                done[i] = True
                continue
            target = np.asarray(lg.target)
            arrived = np.linalg.norm(target - quad.pos[i]) < fp.arrive_radius
            if lg.label != "land" and arrived and np.linalg.norm(quad.vel[i]) < fp.arrive_speed:
                if hover_left[i] < 0.0:
                    hover_left[i] = lg.hover
                hover_left[i] -= fp.dt
                if hover_left[i] <= 0.0:
                    leg_start[i] = target
                    leg[i] += 1
                    hover_left[i] = -1.0
                    lg = plans[i].legs[leg[i]]
                    target = np.asarray(lg.target)
            cmd[i] = follow_command(fp, lg, leg_start[i], target, quad.pos[i], float(quad.yaw[i]))
            if not quad.landed[i]:
                cmd[i, :3] += world_to_body(gust[i], float(quad.yaw[i]))
        if done.all():
            break
        quad.step(cmd, fp.dt, active=~done)
        if quad.collided.any():
            i = int(np.flatnonzero(quad.collided)[0])
            raise RuntimeError(
                f"flight {i} ({plans[i].uav}) collided at t={steps * fp.dt:.1f} s at "
                f"{np.round(quad.pos[i], 2).tolist()} on leg {leg[i]} to {plans[i].legs[leg[i]].target}"
            )
        steps += 1
    t = np.arange(len(rows["pos"])) * fp.dt
    return FlightTruth(
        t=t,
        pos=np.stack(rows["pos"], axis=1),
        vel=np.stack(rows["vel"], axis=1),
        attitude=np.stack(rows["att"], axis=1),
        floor_z=np.stack(rows["floor"], axis=1),
        active=np.stack(rows["active"], axis=1),
        labels=np.array(rows["label"], dtype=object).T,
        plans=list(plans),
    )
