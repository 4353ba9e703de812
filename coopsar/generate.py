"""Seeded procedural scenarios: random halls, walls, obstacles, platforms and graphs.

Used by training (guidance courses, allocator instances), tests (hypothesis strategies)
and benchmarks. The same ``(seed, parameters)`` always gives the same scenario, and every
generated scenario passes full validation (connected graph, nodes in free space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsar.geometry import Boxes, clearance, floor_height
from coopsar.scenario import Scenario, ScenarioError, parse_scenario

WALL_HEIGHT = 2.4
WALL_THICKNESS = 0.1
FLIGHT_HEIGHT = 1.0


@dataclass(frozen=True)
class GeneratorConfig:
    """What to generate.

    Attributes:
        n_uavs: number of UAVs, each with its own home node.
        n_tasks: number of task nodes.
        n_waypoints: extra routing nodes.
        size: hall size ``(x, y)`` in metres; default grows with the node count.
        n_walls: interior walls (each with a 2 m gap somewhere along it).
        n_obstacles: free-standing boxes.
        platform: add a 1 m raised floor in one corner.
        radius: UAV radius in metres.
    """

    n_uavs: int = 2
    n_tasks: int = 10
    n_waypoints: int = 0
    size: tuple[float, float] | None = None
    n_walls: int = 2
    n_obstacles: int = 3
    platform: bool = False
    radius: float = 0.4


def _box(ident: str, kind: str, lo: list[float], hi: list[float]) -> dict:
    return {"id": ident, "kind": kind, "min": lo, "max": hi}


def _hall(w: float, h: float) -> list[dict]:
    t, z = WALL_THICKNESS, WALL_HEIGHT
    return [
        _box("wall_south", "wall", [-t, -t, 0], [w + t, 0, z]),
        _box("wall_north", "wall", [-t, h, 0], [w + t, h + t, z]),
        _box("wall_west", "wall", [-t, 0, 0], [0, h, z]),
        _box("wall_east", "wall", [w, 0, 0], [w + t, h, z]),
    ]


def _interior(
    rng: np.random.Generator, cfg: GeneratorConfig, w: float, h: float
) -> tuple[list[dict], list[list[float]]]:
    """Interior boxes, and waypoints through the 2.2 m doorway of each partition wall.

    Partitions run across the hall at distinct x positions (so they never cross), each
    with one doorway; obstacles keep 1.5 m from doorways so every room stays reachable.
    """
    boxes: list[dict] = []
    doors: list[list[float]] = []
    t, z, door = WALL_THICKNESS, WALL_HEIGHT, 2.2
    for i in range(cfg.n_walls):
        at = w * (i + 1) / (cfg.n_walls + 1) + float(rng.uniform(-0.3, 0.3))
        gap_lo = float(rng.uniform(0.0, h - door))
        for k, (a, b) in enumerate([(0.0, gap_lo), (gap_lo + door, h)]):
            if b - a >= 0.3:
                boxes.append(_box(f"wall{i}_{k}", "wall", [at, a, 0], [at + t, b, z]))
        mid = round(gap_lo + door / 2, 3)
        for dx in (-1.0, 0.0, 1.0):
            doors.append([round(at + t / 2 + dx, 3), mid, FLIGHT_HEIGHT])
    placed = 0
    while placed < cfg.n_obstacles:
        sx, sy = rng.uniform(0.3, 1.2, size=2)
        cx, cy = rng.uniform(1.0, w - 1.0), rng.uniform(1.0, h - 1.0)
        if doors and min(np.hypot(cx - d[0], cy - d[1]) for d in doors) < 1.5 + max(sx, sy) / 2:
            continue
        top = float(rng.choice([0.8, 1.5, WALL_HEIGHT]))
        lo, hi = [cx - sx / 2, cy - sy / 2, 0], [cx + sx / 2, cy + sy / 2, top]
        boxes.append(_box(f"obstacle{placed}", "obstacle", lo, hi))
        placed += 1
    if cfg.platform:
        pw, ph = min(4.0, w / 3), min(3.5, h / 2)
        boxes.append(_box("platform", "platform", [w - pw, h - ph, 0], [w, h, 1.0]))
    return boxes, doors


def _sample_nodes(rng: np.random.Generator, boxes: Boxes, w: float, h: float, n: int, margin: float) -> np.ndarray:
    pts: list[np.ndarray] = []
    tries = 0
    while len(pts) < n and tries < 200 * n:
        tries += 1
        xy = rng.uniform([margin, margin], [w - margin, h - margin])
        p = np.array([xy[0], xy[1], float(floor_height(xy, boxes)) + FLIGHT_HEIGHT])
        if clearance(p[None], boxes)[0] <= margin:
            continue
        if pts and np.min(np.linalg.norm(np.array(pts)[:, :2] - p[:2], axis=1)) < 0.8:
            continue
        pts.append(p)
    if len(pts) < n:
        raise ScenarioError(
            [("$.graph.nodes", f"could not place {n} nodes in a {w:.1f} x {h:.1f} m hall")], "generator"
        )
    return np.round(np.array(pts), 3)


def generate_scenario(seed: int, cfg: GeneratorConfig | None = None, attempts: int = 30) -> Scenario:
    """A random, valid scenario for ``seed``.

    Raises:
        ScenarioError: when no valid layout is found in ``attempts`` tries.
    """
    cfg = cfg or GeneratorConfig()
    rng = np.random.default_rng(seed)
    n_nodes = cfg.n_uavs + cfg.n_tasks + cfg.n_waypoints
    w, h = cfg.size or (float(max(8.0, 2.8 * np.sqrt(n_nodes) * 1.4)), float(max(6.0, 2.8 * np.sqrt(n_nodes))))
    last: ScenarioError | None = None
    for _ in range(attempts):
        inner, doors = _interior(rng, cfg, w, h)
        box_dicts = _hall(w, h) + inner
        boxes = Boxes(
            np.array([b["min"] for b in box_dicts], float),
            np.array([b["max"] for b in box_dicts], float),
            np.array([b["kind"] == "platform" for b in box_dicts]),
        )
        try:
            pts = _sample_nodes(rng, boxes, w, h, n_nodes, cfg.radius + 0.15)
        except ScenarioError as exc:
            last = exc
            continue
        data = _assemble(seed, cfg, w, h, box_dicts, pts, doors)
        try:
            return parse_scenario(data, f"generated(seed={seed})")
        except ScenarioError as exc:
            last = exc
    assert last is not None
    raise last


def _assemble(
    seed: int, cfg: GeneratorConfig, w: float, h: float, boxes: list[dict], pts: np.ndarray, doors: list[list[float]]
) -> dict:
    nodes, uavs = [], []
    for i in range(cfg.n_uavs):
        p = pts[i].tolist()
        nodes.append({"id": f"H{i + 1}", "position": p, "kind": "home"})
        uavs.append(
            {
                "id": f"uav{i + 1}",
                "home": {"position": [p[0], p[1], round(p[2] - FLIGHT_HEIGHT, 3)], "yaw": 0.0},
                "radius": cfg.radius,
                "home_node": f"H{i + 1}",
            }
        )
    for j in range(cfg.n_tasks):
        nodes.append({"id": f"T{j + 1}", "position": pts[cfg.n_uavs + j].tolist(), "kind": "task"})
    for k in range(cfg.n_waypoints):
        nodes.append({"id": f"W{k + 1}", "position": pts[cfg.n_uavs + cfg.n_tasks + k].tolist(), "kind": "waypoint"})
    for k, door in enumerate(doors):
        nodes.append({"id": f"G{k + 1}", "position": door, "kind": "waypoint"})
    return {
        "version": 1,
        "name": f"generated-{seed}",
        "description": f"Procedural scenario, seed {seed}: {cfg}",
        "arena": {"min": [-0.5, -0.5, 0.0], "max": [w + 0.5, h + 0.5, 3.0], "boxes": boxes},
        "uavs": uavs,
        "graph": {"nodes": nodes},
        "missions": [{"type": "mapping", "id": "mapping", "return_home": True}],
    }
