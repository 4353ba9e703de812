"""Semantic checks of a parsed scenario, each problem reported with its JSON path.

Pydantic checks types and ranges; these check meaning against geometry: ids are unique,
nodes sit in free space above a floor and inside the arena, explicit edges are flyable,
the graph is connected, and missions name nodes that exist and have the right kind.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from coopsar.geometry import Boxes, clearance, floor_height, points_in_boxes, segment_clear
from coopsar.scenario import DeliveryMission, MappingMission, Scenario

Problem = tuple[str, str]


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
    floor = floor_height(pos, boxes)
    gap = clearance(pos, boxes)
    lo, hi = np.array(s.arena.min), np.array(s.arena.max)
    radius = s.clearance
    for i, n in enumerate(s.graph.nodes):
        path = f"$.graph.nodes[{i}].position"
        if np.any(pos[i] < lo) or np.any(pos[i] > hi):
            out.append((path, f"node {n.id!r} lies outside the arena bounds"))
        elif pos[i, 2] < floor[i]:
            out.append((path, f"node {n.id!r} is below the floor (z={pos[i, 2]:.2f} < {floor[i]:.2f})"))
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
