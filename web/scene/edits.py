"""Waypoint-graph edits, validated exactly like a scenario file on load.

Every edit (from the 3-D editor or any other caller) is applied to a copy of the
scenario's JSON form and the result goes through :func:`coopsar.scenario.parse_scenario`,
the same all-or-nothing validation a file gets when it is loaded. A refused edit raises
:class:`EditRefused` with the human-readable reasons, and the previous scenario stays in
force. Nothing here imports viser, so the rules are testable and reusable by REST.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from coopsar.geometry import Boxes, segment_clear
from coopsar.graph import WaypointGraph
from coopsar.scenario import NodeKind, Scenario, ScenarioError, parse_scenario

Vec3 = tuple[float, float, float]
NODE_KINDS: tuple[NodeKind, ...] = ("task", "waypoint", "home", "delivery")
_PREFIX: dict[str, str] = {"task": "T", "waypoint": "W", "home": "H", "delivery": "D"}


@dataclass(frozen=True)
class AddNode:
    """Add a node; with explicit edges it is joined to every node in line of sight."""

    position: Vec3
    kind: NodeKind = "waypoint"
    node_id: str | None = None
    op: Literal["add_node"] = "add_node"


@dataclass(frozen=True)
class MoveNode:
    """Move a node to a new position."""

    node_id: str
    position: Vec3
    op: Literal["move_node"] = "move_node"


@dataclass(frozen=True)
class DeleteNode:
    """Delete a node and the edges that touch it."""

    node_id: str
    op: Literal["delete_node"] = "delete_node"


@dataclass(frozen=True)
class Connect:
    """Add an explicit edge between two nodes."""

    a: str
    b: str
    op: Literal["connect"] = "connect"


@dataclass(frozen=True)
class Disconnect:
    """Remove the edge between two nodes."""

    a: str
    b: str
    op: Literal["disconnect"] = "disconnect"


@dataclass(frozen=True)
class SetKind:
    """Change a node's kind (task, waypoint, home, delivery)."""

    node_id: str
    kind: NodeKind
    op: Literal["set_kind"] = "set_kind"


GraphEdit = AddNode | MoveNode | DeleteNode | Connect | Disconnect | SetKind


class EditRefused(ValueError):
    """An edit that would leave an invalid scenario (or that a running mission forbids).

    Attributes:
        reason: one line for the operator.
        problems: ``(json_path, message)`` pairs from validation, if any.
    """

    def __init__(self, reason: str, problems: list[tuple[str, str]] | None = None) -> None:
        self.reason = reason
        self.problems = problems or []
        super().__init__(reason)


@dataclass(frozen=True)
class EditResult:
    """A validated edit: the new scenario and the node the edit concerned."""

    scenario: Scenario
    edit: GraphEdit
    node_id: str | None
    summary: str


def describe(edit: GraphEdit) -> str:
    """One line naming an edit, for logs and event streams."""
    if isinstance(edit, AddNode):
        return f"add {edit.kind} node at ({edit.position[0]:.2f}, {edit.position[1]:.2f}, {edit.position[2]:.2f})"
    if isinstance(edit, MoveNode):
        x, y, z = edit.position
        return f"move node {edit.node_id} to ({x:.2f}, {y:.2f}, {z:.2f})"
    if isinstance(edit, DeleteNode):
        return f"delete node {edit.node_id}"
    if isinstance(edit, Connect):
        return f"connect {edit.a}-{edit.b}"
    if isinstance(edit, Disconnect):
        return f"disconnect {edit.a}-{edit.b}"
    return f"set node {edit.node_id} kind to {edit.kind}"


def edit_from_dict(data: dict[str, Any]) -> GraphEdit:
    """Build an edit from its JSON form (``{"op": "move_node", ...}``).

    Raises:
        EditRefused: on an unknown ``op`` or missing/ill-typed fields.
    """
    ops: dict[str, type] = {
        "add_node": AddNode,
        "move_node": MoveNode,
        "delete_node": DeleteNode,
        "connect": Connect,
        "disconnect": Disconnect,
        "set_kind": SetKind,
    }
    op = data.get("op")
    if op not in ops:
        raise EditRefused(f"unknown edit op {op!r}; expected one of {sorted(ops)}")
    fields = {k: v for k, v in data.items() if k != "op"}
    if "position" in fields:
        pos = fields["position"]
        if not (isinstance(pos, list | tuple) and len(pos) == 3 and all(isinstance(v, int | float) for v in pos)):
            raise EditRefused("position must be three numbers [x, y, z]")
        fields["position"] = tuple(float(v) for v in pos)
    if "kind" in fields and fields["kind"] not in NODE_KINDS:
        raise EditRefused(f"unknown node kind {fields['kind']!r}; expected one of {list(NODE_KINDS)}")
    try:
        return ops[op](**fields)
    except TypeError as exc:
        raise EditRefused(f"bad fields for {op}: {exc}") from None


def new_node_id(scenario: Scenario, kind: str) -> str:
    """The smallest unused id of the form ``T12``/``W3``/``H2``/``D4`` for ``kind``."""
    used = {n.id for n in scenario.graph.nodes}
    prefix = _PREFIX.get(kind, "N")
    k = 1
    while f"{prefix}{k}" in used:
        k += 1
    return f"{prefix}{k}"


def _explicit_edges(scenario: Scenario) -> list[list[str]]:
    if scenario.graph.edges is not None:
        return [list(e) for e in scenario.graph.edges]
    return [[e.a, e.b] for e in WaypointGraph(scenario).edges]


def _find(nodes: list[dict[str, Any]], node_id: str) -> dict[str, Any]:
    for n in nodes:
        if n["id"] == node_id:
            return n
    raise EditRefused(f"unknown node {node_id!r}")


def _same(edge: list[str], a: str, b: str) -> bool:
    return {edge[0], edge[1]} == {a, b}


def _humanise(problems: list[tuple[str, str]]) -> str:
    return "; ".join(msg for _, msg in problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else "")


def apply_edit(scenario: Scenario, edit: GraphEdit) -> EditResult:
    """Apply ``edit`` to a copy of ``scenario`` and validate the result like a loaded file.

    Raises:
        EditRefused: when the edited scenario would be invalid (an edge through a wall, a
            node inside an obstacle, a disconnected graph, a mission naming a deleted
            node...), or the edit names nothing that exists.
    """
    data = scenario.model_dump(mode="json", exclude_none=True)
    nodes: list[dict[str, Any]] = data["graph"]["nodes"]
    node_id: str | None = None
    if isinstance(edit, AddNode):
        node_id = edit.node_id or new_node_id(scenario, edit.kind)
        if any(n["id"] == node_id for n in nodes):
            raise EditRefused(f"node id {node_id!r} is already taken")
        nodes.append({"id": node_id, "position": list(edit.position), "kind": edit.kind})
        if scenario.graph.edges is not None:
            data["graph"]["edges"] = _explicit_edges(scenario) + _line_of_sight(scenario, node_id, edit.position)
    elif isinstance(edit, MoveNode):
        node_id = edit.node_id
        _find(nodes, node_id)["position"] = list(edit.position)
    elif isinstance(edit, DeleteNode):
        node_id = edit.node_id
        _find(nodes, node_id)
        data["graph"]["nodes"] = [n for n in nodes if n["id"] != node_id]
        if scenario.graph.edges is not None:
            data["graph"]["edges"] = [e for e in _explicit_edges(scenario) if node_id not in e]
    elif isinstance(edit, Connect | Disconnect):
        _find(nodes, edit.a)
        _find(nodes, edit.b)
        if edit.a == edit.b:
            raise EditRefused(f"cannot connect node {edit.a!r} to itself")
        edges = _explicit_edges(scenario)
        present = any(_same(e, edit.a, edit.b) for e in edges)
        if isinstance(edit, Connect):
            if present:
                raise EditRefused(f"nodes {edit.a!r} and {edit.b!r} are already connected")
            edges.append([edit.a, edit.b])
        else:
            if not present:
                raise EditRefused(f"nodes {edit.a!r} and {edit.b!r} are not connected")
            edges = [e for e in edges if not _same(e, edit.a, edit.b)]
        data["graph"]["edges"] = edges
    elif isinstance(edit, SetKind):
        node_id = edit.node_id
        if edit.kind not in NODE_KINDS:
            raise EditRefused(f"unknown node kind {edit.kind!r}")
        _find(nodes, node_id)["kind"] = edit.kind
    else:  # pragma: no cover - the union is closed
        raise EditRefused(f"unsupported edit {edit!r}")
    try:
        new = parse_scenario(data, "graph edit")
    except ScenarioError as exc:
        raise EditRefused(f"{describe(edit)} refused: {_humanise(exc.problems)}", exc.problems) from None
    return EditResult(new, edit, node_id, describe(edit) if not isinstance(edit, AddNode) else f"added {node_id}")


def _line_of_sight(scenario: Scenario, node_id: str, position: Vec3) -> list[list[str]]:
    """Edges from a new node to every existing node it can see with the graph clearance."""
    others = scenario.graph.nodes
    if not others:
        return []
    p1 = np.array([n.position for n in others], dtype=np.float64)
    p0 = np.broadcast_to(np.asarray(position, dtype=np.float64), p1.shape)
    ok = segment_clear(p0, p1, Boxes.from_scenario(scenario), scenario.clearance)
    return [[node_id, n.id] for n, keep in zip(others, ok, strict=True) if keep]


_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def safe_scenario_name(name: str) -> str:
    """Check a file name for "save as": letters, digits, ``_ - .``, ending in ``.json``.

    Raises:
        EditRefused: for names with path separators, leading dots or odd characters.
    """
    name = name.strip()
    if not name.endswith(".json"):
        name += ".json"
    if not _SAFE_NAME.match(name) or ".." in name:
        raise EditRefused(f"bad file name {name!r}: use letters, digits, '_', '-' and '.' only")
    return name
