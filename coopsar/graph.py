"""The waypoint graph: collision-free edges, all-pairs shortest paths, node-path expansion.

This is the cost model of the whole system. The allocator sees shortest-path distances
between UAVs and tasks; missions expand a task-to-task move into the node path the UAV
actually flies (through intermediate nodes when the direct segment is blocked); conflict
detection time-parameterises those paths. It lives beside the schema (not in ``gcs``)
because scenario validation needs its connectivity check and the simulator samples goals
from it; ``gcs`` builds on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from coopsar.geometry import Boxes, segment_clear
from coopsar.schema import Scenario


@dataclass(frozen=True)
class Edge:
    """An undirected, flyable edge with its length in metres."""

    a: str
    b: str
    length: float


class NoPathError(LookupError):
    """Two nodes are not connected in the graph."""


class WaypointGraph:
    """Edges, shortest paths and path expansion for one scenario's graph.

    Args:
        scenario: the scenario whose ``graph`` to build.
        clearance: swept-sphere clearance for line-of-sight edges; default
            ``scenario.clearance`` (the largest UAV radius unless the file says otherwise).
    """

    def __init__(self, scenario: Scenario, clearance: float | None = None) -> None:
        self.scenario = scenario
        self.clearance = scenario.clearance if clearance is None else clearance
        self.boxes = Boxes.from_scenario(scenario)
        self.ids: list[str] = [n.id for n in scenario.graph.nodes]
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.ids)}
        self.kinds: dict[str, str] = {n.id: n.kind for n in scenario.graph.nodes}
        self.positions: NDArray[np.float64] = np.array(
            [n.position for n in scenario.graph.nodes], dtype=np.float64
        ).reshape(-1, 3)
        self.edges: list[Edge] = self._build_edges()
        self.adjacency = self._adjacency()
        self.dist, self._pred = shortest_path(self.adjacency, method="D", directed=False, return_predecessors=True)

    def _build_edges(self) -> list[Edge]:
        n = len(self.ids)
        if self.scenario.graph.edges is not None:
            pairs = [(self.index[a], self.index[b]) for a, b in self.scenario.graph.edges]
        else:
            iu, ju = np.triu_indices(n, k=1)
            pairs = list(zip(iu.tolist(), ju.tolist(), strict=True))
            if pairs:
                i_arr, j_arr = np.array(pairs).T
                ok = segment_clear(self.positions[i_arr], self.positions[j_arr], self.boxes, self.clearance)
                pairs = [p for p, keep in zip(pairs, ok, strict=True) if keep]
        seen: set[tuple[int, int]] = set()
        edges = []
        for i, j in pairs:
            key = (min(i, j), max(i, j))
            if key in seen:
                continue
            seen.add(key)
            length = float(np.linalg.norm(self.positions[i] - self.positions[j]))
            edges.append(Edge(self.ids[key[0]], self.ids[key[1]], length))
        return edges

    def _adjacency(self) -> csr_matrix:
        n = len(self.ids)
        if not self.edges:
            return csr_matrix((n, n))
        rows = [self.index[e.a] for e in self.edges]
        cols = [self.index[e.b] for e in self.edges]
        # csgraph treats explicit zeros as missing edges; coincident nodes get a tiny length.
        data = [max(e.length, 1e-9) for e in self.edges]
        return csr_matrix((data, (rows, cols)), shape=(n, n))

    def components(self) -> list[set[str]]:
        """Connected components, as sets of node ids."""
        count, labels = connected_components(self.adjacency, directed=False)
        groups: list[set[str]] = [set() for _ in range(count)]
        for node, label in zip(self.ids, labels, strict=True):
            groups[label].add(node)
        return groups

    def has_edge(self, a: str, b: str) -> bool:
        i, j = self.index[a], self.index[b]
        return bool(self.adjacency[i, j] or self.adjacency[j, i])

    def distance(self, a: str, b: str) -> float:
        """Shortest flyable path length between two nodes (``inf`` if disconnected)."""
        return float(self.dist[self.index[a], self.index[b]])

    def path(self, a: str, b: str) -> list[str]:
        """Node path from ``a`` to ``b`` inclusive, through intermediate nodes as needed.

        Raises:
            NoPathError: when ``b`` cannot be reached from ``a``.
        """
        i, j = self.index[a], self.index[b]
        if i == j:
            return [a]
        if not np.isfinite(self.dist[i, j]):
            raise NoPathError(f"no path from {a!r} to {b!r}")
        out = [j]
        while out[-1] != i:
            out.append(int(self._pred[i, out[-1]]))
        return [self.ids[k] for k in reversed(out)]

    def path_length(self, nodes: list[str]) -> float:
        """Length of a node path flown segment by segment."""
        if len(nodes) < 2:
            return 0.0
        pts = self.positions[[self.index[n] for n in nodes]]
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def position(self, node: str) -> NDArray[np.float64]:
        return self.positions[self.index[node]]

    def nearest(self, point: NDArray[np.float64], kinds: tuple[str, ...] | None = None) -> str:
        """Id of the node nearest ``point`` (optionally among the given kinds)."""
        cand = [i for i, n in enumerate(self.ids) if kinds is None or self.kinds[n] in kinds]
        if not cand:
            raise LookupError(f"no node of kind {kinds}")
        d = np.linalg.norm(self.positions[cand] - np.asarray(point), axis=1)
        return self.ids[cand[int(np.argmin(d))]]

    def home_node(self, uav_id: str) -> str:
        """The node a UAV starts and ends at: its ``home_node`` or the nearest home node."""
        uav = self.scenario.uav(uav_id)
        if uav.home_node is not None:
            return uav.home_node
        return self.nearest(np.array(uav.home.position), kinds=("home",))

    def of_kind(self, kind: str) -> list[str]:
        return [n for n in self.ids if self.kinds[n] == kind]
