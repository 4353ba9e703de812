"""Semantic checks of a parsed scenario, each problem reported with its JSON path.

Pydantic checks types and ranges; these check meaning against geometry: ids are unique,
nodes sit in free space above a floor and inside the arena, explicit edges are flyable,
the graph is connected, and missions name nodes that exist and have the right kind.

Problems refuse a scenario. Warnings (:func:`semantic_warnings`) do not: they flag what is
valid but known to fly badly, such as an edge through a gap narrower than the narrowest one
the deployed flight stack has been measured to pass (:data:`PASSABLE_GAP_MARGIN`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from coopsar.geometry import (
    Boxes,
    clearance,
    floor_height,
    platform_containing,
    points_in_boxes,
    segment_box_distance,
    segment_clear,
)
from coopsar.objects import object_envelope, object_parts
from coopsar.schema import Clutter, DeliveryMission, MappingMission, Scenario, Target

Problem = tuple[str, str]

#: The narrowest door or aisle the deployed flight stack (policy + safety layer + path
#: follower) is known to pass is ``2 * radius + PASSABLE_GAP_MARGIN`` wide, metres. Measured
#: with ``coopsar bench gaps`` (learned policy, 0.4 m UAV): every width from 0.95 m to 1.4 m
#: passed 10 of 10 runs with no contact, doors and aisles alike, so 0.95 - 2 x 0.4 = 0.15 m;
#: at 0.90 and 0.85 m it stopped at the gap's mouth in 5 of 5 runs, without contact (the
#: safety layer's stop range, radius + 0.06 m, leaves no closing speed under 0.92 m). An
#: edge is flyable by the graph's rule at a clearance of one radius, but one that keeps less
#: than ``radius + PASSABLE_GAP_MARGIN / 2`` from every box runs through a narrower gap than
#: any measured and gets a warning.
PASSABLE_GAP_MARGIN = 0.15


@dataclass
class ValidationReport:
    """The outcome of checking a scenario: problems refuse it, warnings do not."""

    problems: list[Problem] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def validate(s: Scenario) -> ValidationReport:
    """All problems of ``s`` and, when it has none, its warnings."""
    problems = semantic_problems(s)
    return ValidationReport(problems, [] if problems else semantic_warnings(s))


def passable_clearance(radius: float) -> float:
    """The edge clearance the deployed stack is known to fly: half the narrowest gap it passes."""
    return radius + PASSABLE_GAP_MARGIN / 2.0


def semantic_warnings(s: Scenario) -> list[Problem]:
    """Edges of a sound scenario that run closer to a box than :func:`passable_clearance`.

    The test uses the largest UAV radius (every UAV may fly every edge). Explicit edges are
    reported at ``$.graph.edges[i]``, line-of-sight edges at ``$.graph``.
    """
    from coopsar.graph import WaypointGraph

    boxes = Boxes.from_scenario(s)
    graph = WaypointGraph(s)
    if not graph.edges or len(boxes) == 0:
        return []
    need = passable_clearance(max(u.radius for u in s.uavs))
    p0 = np.array([graph.position(e.a) for e in graph.edges])
    p1 = np.array([graph.position(e.b) for e in graph.edges])
    gap = segment_box_distance(p0, p1, boxes).min(axis=-1)
    explicit = {frozenset(pair): i for i, pair in enumerate(s.graph.edges or [])}
    out: list[Problem] = []
    for e, g in zip(graph.edges, gap, strict=True):
        if g >= need:
            continue
        i = explicit.get(frozenset((e.a, e.b)))
        path = "$.graph" if i is None else f"$.graph.edges[{i}]"
        out.append(
            (
                path,
                f"edge {e.a!r}-{e.b!r} passes {g:.3f} m from the nearest box, closer than the {need:.3f} m "
                f"clearance (a {2 * need:.3f} m gap) the deployed flight stack is measured to pass",
            )
        )
    return out


def semantic_problems(s: Scenario) -> list[Problem]:
    """All semantic problems of ``s`` (empty when the scenario is sound)."""
    problems = _duplicate_ids(s)
    boxes = Boxes.from_scenario(s)
    problems += _node_placement(s, boxes)
    problems += _uav_placement(s, boxes)
    if problems:
        return problems
    problems += _edges(s, boxes)
    problems += _missions(s)
    if not problems:
        problems += _connectivity(s)
    if not problems:
        problems += _objects(s, boxes)
    return problems


def _duplicate_ids(s: Scenario) -> list[Problem]:
    out: list[Problem] = []
    groups = {
        "arena.boxes": [b.id for b in s.arena.boxes],
        "uavs": [u.id for u in s.uavs],
        "graph.nodes": [n.id for n in s.graph.nodes],
        "missions": [m.id for m in s.missions],
        "targets": [t.id for t in s.targets],
    }
    for path, ids in groups.items():
        seen: Counter[str] = Counter()
        for i, ident in enumerate(ids):
            seen[ident] += 1
            if seen[ident] == 2:
                out.append((f"$.{path}[{i}].id", f"duplicate id {ident!r}"))
    return out


def _node_placement(s: Scenario, boxes: Boxes) -> list[Problem]:
    out: list[Problem] = []
    if not s.graph.nodes:
        return [("$.graph.nodes", "the graph has no nodes")]
    pos = np.array([n.position for n in s.graph.nodes], dtype=np.float64)
    inside = points_in_boxes(pos, boxes)
    floor = floor_height(pos, boxes, ground=s.arena.min[2])
    in_platform = platform_containing(pos, boxes)
    gap = clearance(pos, boxes)
    lo, hi = np.array(s.arena.min), np.array(s.arena.max)
    radius = s.clearance
    for i, n in enumerate(s.graph.nodes):
        path = f"$.graph.nodes[{i}].position"
        if np.any(pos[i] < lo) or np.any(pos[i] > hi):
            out.append((path, f"node {n.id!r} lies outside the arena bounds"))
        elif pos[i, 2] < floor[i]:
            out.append((path, f"node {n.id!r} is below the floor (z={pos[i, 2]:.2f} < {floor[i]:.2f})"))
        elif in_platform[i] >= 0:
            top = boxes.hi[in_platform[i], 2]
            out.append((path, f"node {n.id!r} is below the floor (z={pos[i, 2]:.2f} < {top:.2f}, inside a platform)"))
        elif inside[i]:
            out.append((path, f"node {n.id!r} is inside an obstacle"))
        elif gap[i] <= radius:
            out.append((path, f"node {n.id!r} is {gap[i]:.2f} m from an obstacle, within clearance {radius:.2f} m"))
    return out


def _uav_placement(s: Scenario, boxes: Boxes) -> list[Problem]:
    out: list[Problem] = []
    node_ids = {n.id for n in s.graph.nodes}
    for i, u in enumerate(s.uavs):
        # Resting on a floor is fine: test a point just above the pose.
        p = np.asarray(u.home.position, dtype=np.float64) + np.array([0.0, 0.0, 0.01])
        if points_in_boxes(p[None], boxes)[0]:
            out.append((f"$.uavs[{i}].home.position", f"UAV {u.id!r} starts inside an obstacle"))
        if u.home_node is not None and u.home_node not in node_ids:
            out.append((f"$.uavs[{i}].home_node", f"unknown node {u.home_node!r}"))
    return out


def _edges(s: Scenario, boxes: Boxes) -> list[Problem]:
    if s.graph.edges is None:
        return []
    out: list[Problem] = []
    pos = {n.id: n.position for n in s.graph.nodes}
    for i, (a, b) in enumerate(s.graph.edges):
        for j, end in enumerate((a, b)):
            if end not in pos:
                out.append((f"$.graph.edges[{i}][{j}]", f"unknown node {end!r}"))
        if a == b:
            out.append((f"$.graph.edges[{i}]", f"edge joins node {a!r} to itself"))
    if out:
        return out
    p0 = np.array([pos[a] for a, _ in s.graph.edges]).reshape(-1, 3)
    p1 = np.array([pos[b] for _, b in s.graph.edges]).reshape(-1, 3)
    ok = segment_clear(p0, p1, boxes, s.clearance)
    for i, (a, b) in enumerate(s.graph.edges):
        if not ok[i]:
            out.append(
                (f"$.graph.edges[{i}]", f"edge {a!r}-{b!r} passes within {s.clearance:.2f} m of a wall or obstacle")
            )
    return out


def _missions(s: Scenario) -> list[Problem]:
    out: list[Problem] = []
    kinds = {n.id: n.kind for n in s.graph.nodes}
    uav_ids = {u.id for u in s.uavs}
    for i, m in enumerate(s.missions):
        base = f"$.missions[{i}]"
        if isinstance(m, MappingMission):
            for j, t in enumerate(m.tasks or []):
                if t not in kinds:
                    out.append((f"{base}.tasks[{j}]", f"unknown node {t!r}"))
                elif kinds[t] != "task":
                    out.append((f"{base}.tasks[{j}]", f"node {t!r} is a {kinds[t]}, not a task"))
            for uav, node in m.final_nodes.items():
                if uav not in uav_ids:
                    out.append((f"{base}.final_nodes.{uav}", f"unknown UAV {uav!r}"))
                if node not in kinds:
                    out.append((f"{base}.final_nodes.{uav}", f"unknown node {node!r}"))
        elif isinstance(m, DeliveryMission):
            for j, p in enumerate(m.points):
                if p.node not in kinds:
                    out.append((f"{base}.points[{j}].node", f"delivery point {p.node!r} is not a graph node"))
                elif kinds[p.node] != "delivery":
                    out.append(
                        (f"{base}.points[{j}].node", f"node {p.node!r} is a {kinds[p.node]}, not a delivery node")
                    )
    return out


def _connectivity(s: Scenario) -> list[Problem]:
    from coopsar.graph import WaypointGraph

    graph = WaypointGraph(s)
    groups = graph.components()
    if len(groups) <= 1:
        return []
    main = max(groups, key=len)
    stray = sorted(n for g in groups if g is not main for n in g)
    return [("$.graph", f"graph is disconnected: {', '.join(stray)} cannot reach {sorted(main)[0]!r}")]


_REST_TOLERANCE = 0.02  # m: how far an object's base may sit from the surface under it


@dataclass
class ObjectCheck:
    """What a target or clutter object is checked against (built once per scenario).

    The graph's edges here are those :class:`coopsar.graph.WaypointGraph` flies (explicit or
    line of sight against the structure), so the check is the fleet's real corridors. Each
    UAV's take-off column (its home on the ground up to its home node) is a corridor too:
    an object there would stand on the take-off pad (issue 25's generated rooms 1201 put
    debris under uav1).
    """

    boxes: Boxes
    arena_lo: np.ndarray
    arena_hi: np.ndarray
    ground: float
    node_ids: list[str]
    node_pos: np.ndarray
    edges: list[tuple[str, str]]
    p0: np.ndarray
    p1: np.ndarray
    clearance: float
    columns: list[tuple[str, str]] = field(default_factory=list)
    c0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    c1: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    placed: list[tuple[np.ndarray, np.ndarray, str]] = field(default_factory=list)
    spacing: float = 0.0

    @classmethod
    def of(cls, s: Scenario, boxes: Boxes | None = None) -> ObjectCheck:
        from coopsar.graph import WaypointGraph

        graph = WaypointGraph(s)
        columns = [(u.id, graph.home_node(u.id)) for u in s.uavs]
        return cls(
            boxes=boxes if boxes is not None else Boxes.from_scenario(s),
            arena_lo=np.array(s.arena.min),
            arena_hi=np.array(s.arena.max),
            ground=float(s.arena.min[2]),
            node_ids=[n.id for n in s.graph.nodes],
            node_pos=np.array([n.position for n in s.graph.nodes], dtype=np.float64).reshape(-1, 3),
            edges=[(e.a, e.b) for e in graph.edges],
            p0=np.array([graph.position(e.a) for e in graph.edges]).reshape(-1, 3),
            p1=np.array([graph.position(e.b) for e in graph.edges]).reshape(-1, 3),
            clearance=s.clearance,
            columns=columns,
            c0=np.array([u.home.position for u in s.uavs], dtype=np.float64).reshape(-1, 3),
            c1=np.array([graph.position(n) for _, n in columns], dtype=np.float64).reshape(-1, 3),
        )

    def support(self, lo: np.ndarray, hi: np.ndarray) -> float:
        """Height of the highest structure top under the footprint ``lo..hi`` not above its base."""
        return _support(lo, hi, self.boxes, self.ground)

    def problem(self, obj: Target | Clutter) -> str | None:
        """Why ``obj`` cannot be where it is (checked against the structure, the graph and the
        objects already :meth:`add`-ed), or ``None``."""
        what = f"{obj.kind} {obj.id!r}"
        lo, hi = object_envelope(obj)
        if np.any(lo < self.arena_lo - 1e-9) or np.any(hi > self.arena_hi + 1e-9):
            return f"{what} extends outside the arena bounds ({_fmt(lo)}..{_fmt(hi)})"
        b = self.boxes
        if len(b):
            hit = np.flatnonzero(np.all(np.minimum(hi, b.hi) - np.maximum(lo, b.lo) > 1e-6, axis=1))
            if hit.size:
                return f"{what} intersects box {b.ids[hit[0]]!r}"
        support = self.support(lo, hi)
        if abs(lo[2] - support) > _REST_TOLERANCE:
            return f"{what} does not rest on a surface: base z={lo[2]:.3f}, surface below {support:.3f}"
        for o_lo, o_hi, label in self.placed:
            if np.all(np.minimum(hi, o_hi) - np.maximum(lo, o_lo) > 1e-6 - self.spacing):
                return f"{what} intersects {label}" if self.spacing == 0.0 else f"{what} is near {label}"
        part_lo, part_hi = object_parts(obj)
        parts = Boxes(part_lo, part_hi, np.zeros(part_lo.shape[0], bool))
        if self.node_pos.shape[0]:
            near = np.flatnonzero(clearance(self.node_pos, parts) <= self.clearance)
            if near.size:
                return f"{what} is within the {self.clearance:.2f} m clearance of node {self.node_ids[near[0]]!r}"
        if (hit := self._first_blocked(self.p0, self.p1, parts)) is not None:
            (a, e), gap = self.edges[hit[0]], hit[1]
            return (
                f"{what} blocks the flight corridor of edge {a!r}-{e!r} "
                f"({gap:.2f} m from it, clearance {self.clearance:.2f} m)"
            )
        if (hit := self._first_blocked(self.c0, self.c1, parts)) is not None:
            (uav, node), gap = self.columns[hit[0]], hit[1]
            return (
                f"{what} blocks the take-off column of {uav!r} (its home up to node {node!r}; "
                f"{gap:.2f} m from it, clearance {self.clearance:.2f} m)"
            )
        return None

    def _first_blocked(self, p0: np.ndarray, p1: np.ndarray, parts: Boxes) -> tuple[int, float] | None:
        """The first segment ``p0[i]-p1[i]`` within the clearance of ``parts``, and its distance."""
        if not p0.shape[0]:
            return None
        gap = segment_box_distance(p0, p1, parts).min(axis=-1)
        bad = np.flatnonzero(gap <= self.clearance)
        return (int(bad[0]), float(gap[bad[0]])) if bad.size else None

    def add(self, obj: Target | Clutter) -> None:
        """Count ``obj`` as placed: later objects must not intersect it."""
        lo, hi = object_envelope(obj)
        self.placed.append((lo, hi, f"{obj.kind} {obj.id!r}"))


def _objects(s: Scenario, boxes: Boxes) -> list[Problem]:
    """Targets and clutter: inside the arena, clear of structure and of each other, resting on a
    surface, and clear of the fleet's nodes and edges by the graph clearance (the graph does not
    know them, so an object on a corridor would be flown into)."""
    items: list[tuple[str, Target | Clutter]] = [(f"$.targets[{i}]", t) for i, t in enumerate(s.targets)]
    items += [(f"$.clutter[{i}]", c) for i, c in enumerate(s.clutter)]
    if not items:
        return []
    check = ObjectCheck.of(s, boxes)
    out: list[Problem] = []
    for path, obj in items:
        why = check.problem(obj)
        if why is not None:
            out.append((f"{path}.position", why))
        check.add(obj)
    return out


def _support(lo: np.ndarray, hi: np.ndarray, boxes: Boxes, ground: float) -> float:
    """Height of the highest structure top under the footprint ``lo..hi`` not above its base."""
    if not len(boxes):
        return ground
    over = np.all((np.minimum(hi[:2], boxes.hi[:, :2]) - np.maximum(lo[:2], boxes.lo[:, :2])) > 1e-6, axis=1)
    tops = boxes.hi[over & (boxes.hi[:, 2] <= lo[2] + _REST_TOLERANCE), 2]
    return float(max(ground, *tops)) if tops.size else ground


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"
