"""``coopsar bench gaps``: the narrowest door and aisle the deployed flight stack passes.

The deployed stack is what ``coopsar agent`` flies: the guidance policy, the safety layer
and the path follower, run by the agent's own :class:`agents.loop.OnboardLoop` in lock step
with the simulator (:class:`agents.lockstep.LockstepFlight`: the SITL's sensors and
:class:`sim.dynamics.Quadrotor` through in-process stand-ins for the links), so a run is
reproducible from its seed and costs no wall-clock waiting.

Each run flies a 4-node path ``S -> A -> B -> G`` through one gap: a door (a wall across the
hall with one opening of the given width) or an aisle (a 4 m corridor between two shelf
blocks). ``S`` and ``G`` are drawn up to 1 m off the gap's axis, the start heading is
random, and each run has its own sensor-noise seed. A run *passes* when the loop reports
arrival at ``G`` within ``time_limit_s`` without contact (the collision sphere touching a
box, :attr:`Quadrotor.collided`). The sweep reports, per kind and width, the pass rate,
the contacts, the mean time of the passing runs and the smallest margin between the sphere
and a box, and the narrowest width from which every wider one passed every run.

It also measures the vehicle's open-loop stopping distance (zero command from a steady
speed), the figure the safety layer's braking model starts from (see
:class:`agents.safety.SafetyConfig`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from agents.lockstep import FlightConfig, LockstepFlight
from agents.lockstep import load_policy as _load_policy
from coopsar.scenario import Scenario, parse_scenario

GapKind = Literal["door", "aisle"]
FLIGHT_Z = 1.0
HALL_X, HALL_Y, HALL_Z = 4.5, 2.5, 3.0


def gap_scenario(kind: GapKind, width: float, radius: float = 0.4) -> Scenario:
    """A hall with one gap of ``width`` metres centred on ``y = 0`` and a path through it.

    Door: a 0.2 m wall across the hall at ``x = 0``. Aisle: two full-length shelf blocks 2 m
    high between ``x = -2`` and ``x = 2``. Nodes ``A`` and ``B`` sit on the gap's axis before
    and after it; ``S`` and ``G`` are placeholders moved per run (:func:`run_once`).

    Raises:
        ScenarioError: when the graph itself refuses the gap (narrower than ``2 * radius``).
    """
    half = width / 2.0
    if kind == "door":
        boxes = [
            {"id": "wall_r", "kind": "wall", "min": [-0.1, -HALL_Y, 0.0], "max": [0.1, -half, HALL_Z]},
            {"id": "wall_l", "kind": "wall", "min": [-0.1, half, 0.0], "max": [0.1, HALL_Y, HALL_Z]},
        ]
        a, b = -1.2, 1.2
    elif kind == "aisle":
        boxes = [
            {"id": "shelf_r", "kind": "obstacle", "min": [-2.0, -HALL_Y, 0.0], "max": [2.0, -half, 2.0]},
            {"id": "shelf_l", "kind": "obstacle", "min": [-2.0, half, 0.0], "max": [2.0, HALL_Y, 2.0]},
        ]
        a, b = -2.6, 2.6
    else:
        raise ValueError(f"gap kind must be 'door' or 'aisle', got {kind!r}")
    nodes = [
        {"id": "S", "position": [-3.7, 0.0, FLIGHT_Z], "kind": "home"},
        {"id": "A", "position": [a, 0.0, FLIGHT_Z]},
        {"id": "B", "position": [b, 0.0, FLIGHT_Z]},
        {"id": "G", "position": [3.7, 0.0, FLIGHT_Z], "kind": "task"},
    ]
    data = {
        "name": f"{kind} {width:.2f} m",
        "arena": {"min": [-HALL_X, -HALL_Y, 0.0], "max": [HALL_X, HALL_Y, HALL_Z], "boxes": boxes},
        "uavs": [{"id": "u1", "home": {"position": [-3.7, 0.0, 0.0]}, "radius": radius}],
        "graph": {"nodes": nodes, "edges": [["S", "A"], ["A", "B"], ["B", "G"]]},
    }
    return parse_scenario(data, f"bench gaps {kind} {width:.2f}")


# ---------------------------------------------------------------------- one run
@dataclass(frozen=True)
class GapConfig:
    """Settings of the sweep.

    Attributes:
        kinds: gap kinds to sweep.
        widths: gap widths, metres.
        runs: runs per kind and width.
        time_limit_s: vehicle seconds a run may take from the start of the path.
        policy: ``learned`` (the shipped weights, as ``coopsar agent`` flies by default) or ``apf``.
        weights: learned-policy weights file (default: the shipped ones).
        radius: the UAV's collision radius, metres (the scenario's and the safety layer's).
        rate_hz: control rate (the agent's default 15 Hz).
        seed: base seed (run ``i`` of a width uses ``seed + i``).
    """

    kinds: tuple[GapKind, ...] = ("door", "aisle")
    widths: tuple[float, ...] = tuple(round(0.95 + 0.05 * i, 2) for i in range(10))
    runs: int = 10
    time_limit_s: float = 40.0
    policy: Literal["learned", "apf"] = "learned"
    weights: str | None = None
    radius: float = 0.4
    rate_hz: float = 15.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")
        if not self.widths or min(self.widths) <= 2 * self.radius:
            raise ValueError(f"widths must be given and exceed 2 x radius ({2 * self.radius:.2f} m), got {self.widths}")
        if self.time_limit_s <= 0:
            raise ValueError(f"time_limit_s must be positive, got {self.time_limit_s}")
        for k in self.kinds:
            if k not in ("door", "aisle"):
                raise ValueError(f"gap kind must be 'door' or 'aisle', got {k!r}")


@dataclass
class RunResult:
    """One flight: passed, contact, time to the goal and the smallest sphere-to-box margin."""

    passed: bool
    contact: bool
    time_s: float
    min_margin_m: float
    emergency_ticks: int
    end: tuple[float, float, float]


def load_policy(cfg: GapConfig) -> tuple[Any, tuple[int, int] | None]:
    """The guidance policy and its depth input shape, as ``coopsar agent`` builds them."""
    return _load_policy(cfg.policy, cfg.weights)


def run_once(
    scenario: Scenario, cfg: GapConfig, policy: Any, depth_shape: tuple[int, int] | None, seed: int
) -> RunResult:
    """Fly ``S -> A -> B -> G`` once through the agent's loop (see the module docstring)."""
    from agents.loop import Phase

    rng = np.random.default_rng(seed)
    pos = {n.id: np.array(n.position, dtype=np.float64) for n in scenario.graph.nodes}
    pos["S"][1], pos["G"][1] = rng.uniform(-1.0, 1.0, 2)
    flight = LockstepFlight(
        scenario,
        pos["S"],
        float(rng.uniform(-math.pi, math.pi)),
        policy,
        depth_shape,
        seed,
        FlightConfig(policy=cfg.policy, radius=cfg.radius, rate_hz=cfg.rate_hz),
    )
    flight.assign([(k, pos[k]) for k in ("S", "A", "B", "G")], task="G", mission="bench")
    loop = flight.loop
    t_fly = None
    limit_ticks = round((cfg.time_limit_s + 10.0) * cfg.rate_hz)
    for _ in range(limit_ticks):
        loop.step(timeout_s=0.0)
        if t_fly is None and loop.phase == Phase.FLY:
            t_fly = flight.t
        if loop.tasks_done or flight.collided:
            break
        if t_fly is not None and flight.t - t_fly > cfg.time_limit_s:
            break
        flight.advance()
    passed = bool(loop.tasks_done) and not flight.collided
    t_goal = flight.t - (t_fly if t_fly is not None else 0.0)
    return RunResult(
        passed=passed,
        contact=flight.collided,
        time_s=round(t_goal, 2),
        min_margin_m=round(flight.min_margin, 3),
        emergency_ticks=flight.emergency_ticks(),
        end=tuple(round(float(v), 2) for v in flight.position),
    )


# ---------------------------------------------------------------------- the sweep
@dataclass
class WidthResult:
    """All runs of one kind and width."""

    kind: str
    width: float
    runs: int
    passed: int
    contacts: int
    mean_time_s: float | None
    min_margin_m: float
    runs_detail: list[dict[str, Any]] = field(default_factory=list)

    @property
    def pass_rate(self) -> float:
        return self.passed / self.runs


def stopping_distance(speeds: tuple[float, ...] = (0.3, 0.6, 1.0), radius: float = 0.4) -> dict[str, float]:
    """Open-loop stopping distance of the simulated vehicle: zero command from steady ``speed``, metres."""
    from sim.dynamics import Quadrotor, QuadrotorParams
    from sim.scene import SimScene

    scene = SimScene.from_scenario(gap_scenario("door", 1.4, radius))
    out = {}
    for v in speeds:
        q = Quadrotor(1, scene, QuadrotorParams(radius=radius))
        q.reset([0], [[-4.0, 0.0, FLIGHT_Z]], [math.pi / 2])  # flying along y, away from every wall
        q.pos[0, 1] = -2.0
        for _ in range(150):
            q.step([[v, 0.0, 0.0, 0.0]], 0.02)
        y0, peak = q.pos[0, 1], q.pos[0, 1]
        for _ in range(150):
            q.step([[0.0, 0.0, 0.0, 0.0]], 0.02)
            peak = max(peak, q.pos[0, 1])
        out[f"{v:g}"] = round(float(peak - y0), 4)
    return out


def run_sweep(cfg: GapConfig, progress: bool = False) -> dict[str, Any]:
    """Fly every kind, width and run; return the figures as one JSON-ready dict."""
    policy, depth_shape = load_policy(cfg)
    started = time.monotonic()
    rows: list[WidthResult] = []
    for kind in cfg.kinds:
        for width in cfg.widths:
            scenario = gap_scenario(kind, width, cfg.radius)
            results = [run_once(scenario, cfg, policy, depth_shape, cfg.seed + i) for i in range(cfg.runs)]
            times = [r.time_s for r in results if r.passed]
            row = WidthResult(
                kind=kind,
                width=width,
                runs=cfg.runs,
                passed=sum(r.passed for r in results),
                contacts=sum(r.contact for r in results),
                mean_time_s=round(float(np.mean(times)), 2) if times else None,
                min_margin_m=min(r.min_margin_m for r in results),
                runs_detail=[asdict(r) for r in results],
            )
            rows.append(row)
            if progress:
                print(f"  {kind} {width:.2f} m: {row.passed}/{row.runs} passed, {row.contacts} contacts", flush=True)
    narrowest = {kind: narrowest_passed([r for r in rows if r.kind == kind]) for kind in cfg.kinds}
    return {
        "config": asdict(cfg),
        "policy": cfg.policy,
        "radius": cfg.radius,
        "target_width": round(2 * cfg.radius + 0.25, 3),
        "narrowest_passed": narrowest,
        "stopping_distance_m": stopping_distance(radius=cfg.radius),
        "wall_s": round(time.monotonic() - started, 1),
        "rows": [{**asdict(r), "pass_rate": r.pass_rate} for r in rows],
    }


def narrowest_passed(rows: list[WidthResult]) -> float | None:
    """The narrowest width from which every width swept passed every run with no contact."""
    best = None
    for r in sorted(rows, key=lambda r: -r.width):
        if r.passed < r.runs or r.contacts:
            break
        best = r.width
    return best


def format_table(result: dict[str, Any]) -> str:
    cfg = result["config"]
    lines = [
        f"bench gaps: deployed stack ({result['policy']} policy + safety layer + path follower), "
        f"radius {result['radius']} m, {cfg['runs']} runs per width, {cfg['time_limit_s']:g} s limit",
        f"{'kind':6s} {'width m':>7s} {'passed':>7s} {'rate':>6s} {'contacts':>8s} {'time s':>7s} "
        f"{'min margin m':>12s}",
    ]
    for r in result["rows"]:
        t = "-" if r["mean_time_s"] is None else f"{r['mean_time_s']:.1f}"
        lines.append(
            f"{r['kind']:6s} {r['width']:7.2f} {r['passed']:3d}/{r['runs']:<3d} {100 * r['pass_rate']:5.0f}% "
            f"{r['contacts']:8d} {t:>7s} {r['min_margin_m']:12.3f}"
        )
    for kind, w in result["narrowest_passed"].items():
        lines.append(f"narrowest {kind} passed by every run from there up: {'none' if w is None else f'{w:.2f} m'}")
    lines.append(f"target: {result['target_width']:.2f} m (2 x radius + 0.25 m)")
    stops = ", ".join(f"{v} m/s: {d:.3f} m" for v, d in result["stopping_distance_m"].items())
    lines.append(f"open-loop stopping distance of the simulated vehicle: {stops}")
    return "\n".join(lines)
