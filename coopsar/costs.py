"""The cost model: what a move between two graph nodes costs, in metres or in seconds of flight.

One module prices moves for everyone: the allocators (through
:func:`gcs.allocation.instance.from_scenario` and :meth:`CostTable.matrix`), the missions and
conflict detection (:meth:`CostModel.segment_costs` time-parameterises a node path), and the
benchmarks. Two models, picked by name:

- ``distance`` (the original model): a move costs its flown length in metres and nodes cost
  nothing. :class:`CostTable` then reproduces :attr:`coopsar.graph.WaypointGraph.dist`
  exactly.
- ``time``: a straight segment costs ``horizontal / cruise_speed + |vertical| / climb_speed``
  seconds. The onboard loop climbs first and then goes (``agents/loop.py``: ``_track`` cuts
  the horizontal speed to a quarter during a climb) and the ledge rule holds a descent until
  the footprint is clear, so the two parts are flown one after the other, not at once; the
  sum is the honest price. The climb limit is the guidance policy's and the safety layer's
  0.3 m/s (``agents.safety.SafetyConfig.vz_max``, ``coopsar.guidance_io.ActionScale.v_z``;
  ``coopsar/`` may not import ``agents``, so it is a parameter here with that default, and a
  test checks the two agree). Shortest paths are recomputed over edge *times*: a detour that
  stays level can beat a climb. Each node visit adds a dwell (:meth:`CostModel.dwell`):

  - mapping pass-through (``pass_through_s``, default 1.5 s): slowing through the pass
    radius, the ``reached`` report and the next assignment's round trip; the issue's offline
    check used the same 1.5 s per node;
  - delivery landing: the descent to ``landing_height`` and the climb back, both at the
    climb limit, plus the point's ``land_duration_s``;
  - synchronised hold (``sync_hold_s``, default 5 s): the expected wait at a synchronised
    delivery for the last peer to report ``ready``, on top of its landing.

  A UAV on the ground pays a take-off (``takeoff_s``, default 4 s) before its first move
  (:meth:`CostModel.start_dwell`): arming, PX4's one second of setpoint stream before
  offboard, and the climb to the first node. ``bench mapping`` measured 3.6 to 4.2 s from
  the assignment to ``airborne`` over 12 take-offs, and each UAV's first leg took 3.9 to
  4.9 s over what the same flights' other legs predict. It is the same for every grounded
  UAV, so it moves no plan of a team that starts together; it is what a team cannot halve
  (two UAVs take off at once), so without it the time bound of ``bench mapping`` promises
  a ratio no team can reach, and it prices a UAV still on the ground against one in the air.

  One matrix prices every UAV, so the team's slowest cruise speed is used
  (:meth:`CostModel.for_scenario`): the shipped teams fly at one speed.

Dwell is charged on arrival: ``matrix[i, j] = shortest_time(i, j) + dwell[j]`` for a task
column ``j``. Every task is visited once, so a route's cost is its flight time plus the
dwell of the tasks it holds, whatever the order; the matrix is no longer symmetric, which
the solvers handle (local search prices segment reversals from both directions).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from coopsar.graph import NoPathError, WaypointGraph
from coopsar.scenario import Scenario

CostKind = Literal["distance", "time"]
KINDS: tuple[str, ...] = ("distance", "time")

CLIMB_SPEED = 0.3
"""Vertical speed limit, m/s: the guidance policy's and the safety layer's ``vz_max``."""

CRUISE_SPEED = 0.6
"""Default horizontal planning speed, m/s (:attr:`coopsar.scenario.UAV.cruise_speed`)."""

PASS_THROUGH_S = 1.5
"""Dwell of a mapping task node flown through, seconds."""

SYNC_HOLD_S = 5.0
"""Expected wait at a synchronised delivery for the last peer, seconds."""

TAKEOFF_S = 4.0
"""A grounded UAV's arming and take-off before its first move, seconds (see the module docstring)."""


@dataclass(frozen=True)
class CostModel:
    """How moves and node visits are priced.

    Attributes:
        kind: ``"distance"`` (metres, no dwell) or ``"time"`` (seconds).
        cruise_speed: horizontal speed, m/s (time model).
        climb_speed: vertical speed for climbs and descents, m/s (time model).
        pass_through_s: dwell of a mapping task node, seconds (time model).
        sync_hold_s: extra dwell of a synchronised delivery, seconds (time model).
        takeoff_s: arming and take-off of a UAV on the ground, seconds (time model).
    """

    kind: CostKind = "distance"
    cruise_speed: float = CRUISE_SPEED
    climb_speed: float = CLIMB_SPEED
    pass_through_s: float = PASS_THROUGH_S
    sync_hold_s: float = SYNC_HOLD_S
    takeoff_s: float = TAKEOFF_S

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"cost model kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        for name in ("cruise_speed", "climb_speed"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"cost model {name} must be a positive speed in m/s, got {v!r}")
        for name in ("pass_through_s", "sync_hold_s", "takeoff_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"cost model {name} must be a non-negative duration in s, got {v!r}")

    @property
    def unit(self) -> str:
        """``"m"`` or ``"s"``."""
        return "m" if self.kind == "distance" else "s"

    @classmethod
    def for_scenario(cls, scenario: Scenario, kind: CostKind | str = "distance", **overrides: float) -> CostModel:
        """The model for a scenario's team: its slowest cruise speed unless ``overrides`` say otherwise."""
        speed = min(u.cruise_speed for u in scenario.uavs)
        return cls(kind=kind, **({"cruise_speed": speed} | overrides))  # type: ignore[arg-type]

    def segment_costs(self, points: ArrayLike) -> NDArray[np.float64]:
        """``(K-1,)`` cost of each straight segment of a ``(K, 3)`` polyline (metres or seconds).

        This is what conflict detection needs to time-parameterise a node path: the
        duration of each segment, flown with the climb and the horizontal move one after
        the other.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = np.diff(p, axis=0)
        if self.kind == "distance":
            return np.linalg.norm(d, axis=1)
        return np.linalg.norm(d[:, :2], axis=1) / self.cruise_speed + np.abs(d[:, 2]) / self.climb_speed

    def flight_times(self, points: ArrayLike, cruise_speed: float) -> NDArray[np.float64]:
        """``(K-1,)`` seconds a UAV cruising at ``cruise_speed`` takes for each segment of a polyline.

        Conflict detection times trajectories with this: under ``distance`` a segment takes
        its length over the cruise speed (the straight-line model the server always used);
        under ``time`` the horizontal part at the cruise speed and the vertical part at the
        climb limit, one after the other (:meth:`segment_costs` at that speed).

        Raises:
            ValueError: a non-positive speed.
        """
        if not (np.isfinite(cruise_speed) and cruise_speed > 0):
            raise ValueError(f"cruise_speed must be a positive speed in m/s, got {cruise_speed!r}")
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = np.diff(p, axis=0)
        if self.kind == "distance":
            return np.linalg.norm(d, axis=1) / cruise_speed
        return np.linalg.norm(d[:, :2], axis=1) / cruise_speed + np.abs(d[:, 2]) / self.climb_speed

    def start_dwell(self, grounded: bool) -> float:
        """What a UAV pays before its first move: the take-off when it is on the ground (0 in the distance model)."""
        return self.takeoff_s if grounded and self.kind == "time" else 0.0

    def dwell(
        self,
        kind: Literal["pass_through", "delivery", "sync", "none"] = "pass_through",
        *,
        drop_m: float = 0.0,
        land_duration_s: float = 0.0,
    ) -> float:
        """Dwell of one node visit (0 in the distance model).

        Args:
            kind: ``pass_through`` (mapping task), ``delivery`` (land and climb back),
                ``sync`` (a synchronised delivery: a landing plus the hold for peers),
                ``none``.
            drop_m: height of the node above the landed UAV (delivery and sync), metres.
            land_duration_s: time on the ground (delivery and sync), seconds.

        Raises:
            ValueError: an unknown kind or a negative height or duration.
        """
        if drop_m < 0 or land_duration_s < 0:
            raise ValueError(f"dwell needs drop_m >= 0 and land_duration_s >= 0, got {drop_m}, {land_duration_s}")
        if kind not in ("pass_through", "delivery", "sync", "none"):
            raise ValueError(f"unknown dwell kind {kind!r}; choose pass_through, delivery, sync or none")
        if self.kind == "distance" or kind == "none":
            return 0.0
        if kind == "pass_through":
            return self.pass_through_s
        landing = 2.0 * drop_m / self.climb_speed + land_duration_s
        return landing + (self.sync_hold_s if kind == "sync" else 0.0)


class CostTable:
    """All-pairs shortest costs and node paths of one graph under one model.

    For the distance model the table is the graph's own ``dist`` and ``path``; for the time
    model, Dijkstra over edge times (so the cheapest path in time may differ from the
    shortest in metres).
    """

    def __init__(self, graph: WaypointGraph, model: CostModel | None = None) -> None:
        self.graph = graph
        self.model = model or CostModel()
        if self.model.kind == "distance":
            self.cost: NDArray[np.float64] = graph.dist
            self._pred: NDArray[np.int32] | None = None
        else:
            self.cost, self._pred = self._dijkstra()
            self.cost.setflags(write=False)  # shared by every mission on the graph (:func:`shared_table`)

    def _dijkstra(self) -> tuple[NDArray[np.float64], NDArray[np.int32]]:
        g = self.graph
        n = len(g.ids)
        if not g.edges:
            return np.where(np.eye(n, dtype=bool), 0.0, np.inf), np.full((n, n), -9999, dtype=np.int32)
        rows = np.array([g.index[e.a] for e in g.edges])
        cols = np.array([g.index[e.b] for e in g.edges])
        seg = np.stack([g.positions[rows], g.positions[cols]], axis=1)
        w = np.maximum(self.model.segment_costs(seg.reshape(-1, 3))[::2], 1e-9)
        adj = csr_matrix((w, (rows, cols)), shape=(n, n))
        return shortest_path(adj, method="D", directed=False, return_predecessors=True)

    def between(self, a: str, b: str) -> float:
        """Cheapest cost from node ``a`` to node ``b`` (``inf`` if disconnected)."""
        return float(self.cost[self.graph.index[a], self.graph.index[b]])

    def path(self, a: str, b: str) -> list[str]:
        """Cheapest node path from ``a`` to ``b`` inclusive.

        Raises:
            NoPathError: when ``b`` cannot be reached from ``a``.
        """
        if self._pred is None:
            return self.graph.path(a, b)
        g = self.graph
        i, j = g.index[a], g.index[b]
        if i == j:
            return [a]
        if not np.isfinite(self.cost[i, j]):
            raise NoPathError(f"no path from {a!r} to {b!r}")
        out = [j]
        while out[-1] != i:
            out.append(int(self._pred[i, out[-1]]))
        return [g.ids[k] for k in reversed(out)]

    def matrix(
        self, start_nodes: Sequence[int], task_nodes: Sequence[int], task_dwell: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """``(N+M, N+M)`` cost matrix for an allocator: start rows first, dwell charged on arrival.

        Args:
            start_nodes: graph indices of the UAVs' nodes (rows ``0..N-1``).
            task_nodes: graph indices of the tasks.
            task_dwell: ``(M,)`` dwell of each task (default 0); use :meth:`CostModel.dwell`.

        Raises:
            ValueError: a dwell vector of the wrong length or with negative entries.
        """
        idx = np.asarray(list(start_nodes) + list(task_nodes), dtype=np.intp)
        out = self.cost.take(idx, axis=0).take(idx, axis=1)  # a new array; twice as fast as np.ix_
        if task_dwell is None:
            return out
        w = np.asarray(task_dwell, dtype=np.float64).reshape(-1)
        if w.shape != (len(task_nodes),) or np.any(w < 0):
            raise ValueError(f"task_dwell must be {len(task_nodes)} non-negative values, got {w.tolist()}")
        n = len(start_nodes)
        out[:, n:] += w[None, :]
        np.fill_diagonal(out, 0.0)
        return out


def shared_table(graph: WaypointGraph, model: CostModel) -> CostTable:
    """The :class:`CostTable` of ``graph`` under ``model``, built once and then shared.

    Every mission on the server's graph plans with the same table; building it (Dijkstra
    over the whole graph under the ``time`` model) in each new mission's first allocation
    held the event loop for milliseconds at every mission start. The tables are kept on the
    graph itself: a table refers to its graph, so a module-level map keyed by the graph
    (even a weak one) would keep every graph ever planned on alive; on the graph, graph and
    tables go together once nothing else holds them (a new scenario's graph replaces the old).
    """
    tables: dict[CostModel, CostTable] = graph.__dict__.setdefault("_cost_tables", {})
    table = tables.get(model)
    if table is None:
        table = tables[model] = CostTable(graph, model)
    return table
