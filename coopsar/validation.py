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
from coopsar.schema import DeliveryMission, MappingMission, Scenario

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
