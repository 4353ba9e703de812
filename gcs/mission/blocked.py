"""Edges a mission has found blocked, and the per-class graphs that plan around them.

A UAV that makes no progress on an edge reports it (:class:`coopsar.protocol.Blocked`).
The edge is then blocked for that UAV's class: every UAV whose radius is at least the
reporter's (an airframe that did not get through stops every larger one; a smaller one
may still pass, and is planned as before). Planning for a UAV uses the waypoint graph
without the edges blocked for it (:func:`without_edges`), so the allocator's reachability
check, the node paths and the conflict reroutes all go around them.

Marks last for the mission: the next mission starts from the scenario's graph, and an edge
still blocked is reported again within the agent's ``after_s``. An operator clears a mark
(``DELETE /api/missions/{id}/blocked``) once the way is free. Marks survive a restart of the
ground station: every mark and every clearing is an event in the store (``edge_blocked``,
``edge_cleared``), and a restored mission replays them in order
(:meth:`BlockedEdges.from_events`), so it does not send a UAV back into a gap it already
failed to pass.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from dataclasses import dataclass

from scipy.sparse.csgraph import shortest_path

from coopsar.graph import WaypointGraph
from gcs.mission.records import Event


def edge_key(a: str, b: str) -> tuple[str, str]:
    """An undirected edge as a sorted pair."""
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class BlockedMark:
    """One blocked edge: blocked for UAVs of ``radius`` or larger since ``t``."""

    a: str
    b: str
    radius: float
    uav_id: str
    t: float
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {
            "a": self.a,
            "b": self.b,
            "radius": self.radius,
            "uav_id": self.uav_id,
            "t": self.t,
            "reason": self.reason,
        }


class BlockedEdges:
    """The blocked edges of one mission, by undirected edge."""

    def __init__(self) -> None:
        self.marks: dict[tuple[str, str], BlockedMark] = {}

    def mark(self, a: str, b: str, radius: float, uav_id: str, t: float, reason: str) -> BlockedMark:
        """Block ``a``-``b`` for UAVs of ``radius`` or larger (a smaller radius widens an existing mark)."""
        key = edge_key(a, b)
        old = self.marks.get(key)
        if old is not None and old.radius <= radius:
            return old
        mark = BlockedMark(key[0], key[1], radius, uav_id, t, reason)
        self.marks[key] = mark
        return mark

    def clear(self, a: str | None = None, b: str | None = None) -> list[BlockedMark]:
        """Remove one mark (``a`` and ``b``) or all of them (neither); returns what was removed.

        Raises:
            KeyError: ``a``-``b`` is not marked.
            ValueError: only one of ``a`` and ``b`` given.
        """
        if a is None and b is None:
            out = list(self.marks.values())
            self.marks.clear()
            return out
        if a is None or b is None:
            raise ValueError("give both ends of the edge (a and b), or neither to clear every mark")
        key = edge_key(a, b)
        if key not in self.marks:
            have = ", ".join(f"{x}-{y}" for x, y in sorted(self.marks)) or "none"
            raise KeyError(f"edge {a}-{b} is not marked blocked; marked: {have}")
        return [self.marks.pop(key)]

    @classmethod
    def from_events(cls, events: Iterable[Event]) -> BlockedEdges:
        """The marks left by a mission's ``edge_blocked`` and ``edge_cleared`` events, oldest first.

        An event without both ends or a radius (a store written by hand) is skipped: a
        restore never fails on it, and the worst case is one more stall before a re-report.
        """
        out = cls()
        for e in events:
            a, b = e.data.get("a"), e.data.get("b")
            if not isinstance(a, str) or not isinstance(b, str):
                continue
            if e.kind == "edge_blocked" and isinstance(e.data.get("radius"), (int, float)):
                stalled = e.data.get("stalled_s")
                why = f"{e.uav_id} made no progress for {stalled:.1f} s" if isinstance(stalled, (int, float)) else ""
                out.mark(a, b, float(e.data["radius"]), e.uav_id or "", e.t, why)
            elif e.kind == "edge_cleared":
                out.marks.pop(edge_key(a, b), None)
        return out

    def for_radius(self, radius: float) -> frozenset[tuple[str, str]]:
        """Edges blocked for a UAV of this radius."""
        return frozenset(k for k, m in self.marks.items() if radius >= m.radius - 1e-9)

    def __len__(self) -> int:
        return len(self.marks)


def without_edges(graph: WaypointGraph, removed: frozenset[tuple[str, str]]) -> WaypointGraph:
    """A copy of ``graph`` without the ``removed`` edges (sorted pairs), shortest paths recomputed.

    Shares positions, boxes and ids with ``graph`` (read-only everywhere); only the edges,
    the adjacency and the all-pairs distances differ. Tens of nodes: under a millisecond.
    """
    g = copy.copy(graph)
    g.edges = [e for e in graph.edges if edge_key(e.a, e.b) not in removed]
    g.adjacency = g._adjacency()
    g.dist, g._pred = shortest_path(g.adjacency, method="D", directed=False, return_predecessors=True)
    return g
