"""Path-conflict detection and resolution between UAVs flying node paths at the same time.

Every assignment the server sends is a node path. Flown at the UAV's cruise speed from a
known start time it becomes a :class:`Trajectory`: a piecewise-linear motion with dwell
intervals (waiting before take-off, landing at a delivery point, hovering at the goal
until the next assignment). Two trajectories are checked for four kinds of conflict:

* ``vertex``: both UAVs within ``vertex_radius`` of the same place (a node, or two nodes
  closer than the radius) in overlapping time windows, widened by ``time_margin_s``;
* ``edge_head_on``: the same corridor edge flown in opposite directions at overlapping times;
* ``edge_following``: the same edge flown in the same direction with a time headway under
  ``following_headway_s`` (the follower would fly in the leader's wake or catch it);
* ``separation``: the exact minimum distance between two segments flown at the same time
  (relative motion is linear on each common time slice, so the minimum is closed-form)
  falls under ``min_separation``.

Resolution follows the paper: the trajectories already committed keep priority and the new
(lower-priority) one yields, either by holding at its start node (a take-off delay, as the
paper held UAV 2 until UAV 1 had cleared the first delivery point) or by a reroute through
other nodes, whichever arrives sooner. :func:`resolve` reports everything it found and did,
so the mission can publish each as an event.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import shortest_path

from coopsar.graph import WaypointGraph

ConflictKind = Literal["vertex", "edge_head_on", "edge_following", "separation"]


@dataclass(frozen=True)
class ConflictConfig:
    """Thresholds of conflict detection and limits of resolution.

    Attributes:
        vertex_radius: two UAVs this close to the same place at once conflict (metres).
        time_margin_s: widening of every node-occupancy window, covering speed errors.
        following_headway_s: minimum time gap between two UAVs entering one edge the same way.
        min_separation: minimum distance between UAVs flying at the same time (metres).
        goal_dwell_s: how long a UAV is assumed to hover at its goal before moving on.
        hold_step_s: granularity of the take-off delays tried when holding.
        max_hold_s: longest hold tried before the conflict is declared unresolved.
        reroutes: how many alternative node paths are tried (each avoids one edge of the
            shortest path).
        max_reroute_ratio: an alternative longer than this times the shortest is not tried.
        reroute_penalty_s: a reroute is chosen over a hold only when it arrives this much
            sooner (flying further costs battery and meets more traffic than hovering).
    """

    vertex_radius: float = 0.9
    time_margin_s: float = 1.0
    following_headway_s: float = 3.0
    min_separation: float = 0.8
    goal_dwell_s: float = 2.0
    hold_step_s: float = 1.0
    max_hold_s: float = 180.0
    reroutes: int = 4
    max_reroute_ratio: float = 1.8
    reroute_penalty_s: float = 10.0


@dataclass(frozen=True)
class Visit:
    """A node of a trajectory: where, and the time interval the UAV is there."""

    node: str
    position: tuple[float, float, float]
    arrive: float
    leave: float


@dataclass(frozen=True)
class Trajectory:
    """A node path flown in time. Between ``visits[i].leave`` and ``visits[i+1].arrive`` the
    UAV moves in a straight line at constant speed; during a visit it stays at the node."""

    uav_id: str
    visits: tuple[Visit, ...]
    priority: int = 0

    @property
    def nodes(self) -> list[str]:
        return [v.node for v in self.visits]

    @property
    def start(self) -> float:
        return self.visits[0].arrive

    @property
    def end(self) -> float:
        return self.visits[-1].leave

    @property
    def arrival(self) -> float:
        """Time the goal (last node) is reached."""
        return self.visits[-1].arrive

    def pieces(self) -> list[tuple[float, float, NDArray[np.float64], NDArray[np.float64]]]:
        """``(t0, t1, p0, p1)`` linear pieces covering the whole trajectory (dwells included)."""
        out = []
        for i, v in enumerate(self.visits):
            p = np.asarray(v.position, dtype=np.float64)
            if v.leave > v.arrive:
                out.append((v.arrive, v.leave, p, p))
            if i + 1 < len(self.visits):
                nxt = self.visits[i + 1]
                out.append((v.leave, nxt.arrive, p, np.asarray(nxt.position, dtype=np.float64)))
        return out

    def position_at(self, t: float) -> NDArray[np.float64]:
        """Where the UAV is at time ``t`` (clamped to the ends)."""
        for t0, t1, p0, p1 in self.pieces():
            if t0 <= t <= t1:
                return p0 if t1 <= t0 else p0 + (p1 - p0) * (t - t0) / (t1 - t0)
        first, last = self.visits[0], self.visits[-1]
        return np.asarray(first.position if t < first.arrive else last.position, dtype=np.float64)

    def delayed(self, delay: float) -> Trajectory:
        """The same path with take-off held ``delay`` seconds longer at the first node."""
        if delay <= 0:
            return self
        first = self.visits[0]
        visits = [Visit(first.node, first.position, first.arrive, first.leave + delay)]
        visits += [Visit(v.node, v.position, v.arrive + delay, v.leave + delay) for v in self.visits[1:]]
        return Trajectory(self.uav_id, tuple(visits), self.priority)


@dataclass(frozen=True)
class Conflict:
    """One predicted conflict between two UAVs."""

    kind: ConflictKind
    uav_a: str
    uav_b: str
    time: float
    distance: float
    where: str

    def describe(self) -> str:
        return (
            f"{self.kind} conflict {self.uav_a}/{self.uav_b} at {self.where} t={self.time:.1f}s d={self.distance:.2f}m"
        )


def timed_path(
    uav_id: str,
    nodes: Sequence[str],
    position: dict[str, tuple[float, float, float]] | WaypointGraph,
    speed: float,
    start: float,
    *,
    start_dwell: float = 0.0,
    goal_dwell: float = 2.0,
    priority: int = 0,
) -> Trajectory:
    """Time-parameterise a node path flown at ``speed`` from time ``start``.

    Args:
        uav_id: the flying UAV.
        nodes: the node path; ``nodes[0]`` is where the UAV is now.
        position: node id -> world position, or the graph to read them from.
        speed: cruise speed, m/s (must be positive).
        start: time the UAV is at ``nodes[0]``.
        start_dwell: seconds it waits there before moving (a hold).
        goal_dwell: seconds it stays at the goal (landing, hovering until the next task).
        priority: higher keeps its path when conflicts are resolved.
    """
    if not nodes:
        raise ValueError("a trajectory needs at least one node")
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")

    def pos(n: str) -> tuple[float, float, float]:
        p = position.position(n) if isinstance(position, WaypointGraph) else position[n]
        return (float(p[0]), float(p[1]), float(p[2]))

    visits: list[Visit] = []
    t = start
    prev = None
    for i, n in enumerate(nodes):
        p = pos(n)
        if prev is not None:
            t += math.dist(prev, p) / speed
        dwell = start_dwell if i == 0 else 0.0
        if i == len(nodes) - 1:
            dwell += goal_dwell
        visits.append(Visit(n, p, t, t + dwell))
        t += dwell
        prev = p
    return Trajectory(uav_id, tuple(visits), priority)


def _overlap(a0: float, a1: float, b0: float, b1: float) -> tuple[float, float] | None:
    lo, hi = max(a0, b0), min(a1, b1)
    return (lo, hi) if lo <= hi else None


def _min_distance(
    t0: float, t1: float, a: tuple[float, float, NDArray, NDArray], b: tuple[float, float, NDArray, NDArray]
) -> tuple[float, float]:
    """Minimum distance between two linear motions over ``[t0, t1]`` and the time it happens."""

    def at(piece: tuple[float, float, NDArray, NDArray], t: float) -> NDArray:
        s0, s1, p0, p1 = piece
        return p0 if s1 <= s0 else p0 + (p1 - p0) * (t - s0) / (s1 - s0)

    r0 = at(a, t0) - at(b, t0)
    if t1 <= t0:
        return float(np.linalg.norm(r0)), t0
    rv = (at(a, t1) - at(b, t1) - r0) / (t1 - t0)
    vv = float(rv @ rv)
    s = 0.0 if vv < 1e-12 else float(np.clip(-(r0 @ rv) / vv, 0.0, t1 - t0))
    return float(np.linalg.norm(r0 + rv * s)), t0 + s


def detect(a: Trajectory, b: Trajectory, cfg: ConflictConfig | None = None) -> list[Conflict]:
    """All conflicts between two trajectories (at most one per kind and place)."""
    cfg = cfg or ConflictConfig()
    out: list[Conflict] = []
    m = cfg.time_margin_s
    for va in a.visits:
        pa = np.asarray(va.position)
        for vb in b.visits:
            d = float(np.linalg.norm(pa - np.asarray(vb.position)))
            if d > cfg.vertex_radius:
                continue
            ov = _overlap(va.arrive - m, va.leave + m, vb.arrive - m, vb.leave + m)
            if ov is not None:
                where = va.node if va.node == vb.node else f"{va.node}~{vb.node}"
                out.append(Conflict("vertex", a.uav_id, b.uav_id, ov[0], d, where))
    for i in range(len(a.visits) - 1):
        ua, wa = a.visits[i], a.visits[i + 1]
        for j in range(len(b.visits) - 1):
            ub, wb = b.visits[j], b.visits[j + 1]
            if ua.node == wa.node or ub.node == wb.node:
                continue
            if (ua.node, wa.node) == (wb.node, ub.node):
                ov = _overlap(ua.leave, wa.arrive, ub.leave, wb.arrive)
                if ov is not None:
                    out.append(Conflict("edge_head_on", a.uav_id, b.uav_id, ov[0], 0.0, f"{ua.node}-{wa.node}"))
            elif (ua.node, wa.node) == (ub.node, wb.node):
                gap = abs(ua.leave - ub.leave)
                together = _overlap(ua.leave, wa.arrive, ub.leave, wb.arrive) is not None
                overtakes = (ua.leave - ub.leave) * (wa.arrive - wb.arrive) <= 0
                if gap < cfg.following_headway_s or (together and overtakes):
                    where = f"{ua.node}-{wa.node}"
                    out.append(Conflict("edge_following", a.uav_id, b.uav_id, max(ua.leave, ub.leave), gap, where))
    best: tuple[float, float] | None = None
    for pa in a.pieces():
        for pb in b.pieces():
            ov = _overlap(pa[0], pa[1], pb[0], pb[1])
            if ov is None:
                continue
            d, t = _min_distance(ov[0], ov[1], pa, pb)
            if d < cfg.min_separation and (best is None or d < best[0]):
                best = (d, t)
    if best is not None:
        where = "({:.1f}, {:.1f}, {:.1f})".format(*a.position_at(best[1]))
        out.append(Conflict("separation", a.uav_id, b.uav_id, best[1], best[0], where))
    return out


def detect_all(
    candidate: Trajectory, others: Sequence[Trajectory], cfg: ConflictConfig | None = None
) -> list[Conflict]:
    """Conflicts of ``candidate`` against every other trajectory."""
    return [c for o in others if o.uav_id != candidate.uav_id for c in detect(candidate, o, cfg)]


@dataclass
class Resolution:
    """Outcome of :func:`resolve`.

    Attributes:
        trajectory: the trajectory to fly (possibly delayed and/or rerouted).
        nodes: its node path.
        hold_s: take-off delay added at the start node.
        rerouted: True when the node path differs from the shortest one.
        found: conflicts the shortest, undelayed path would have had.
        remaining: conflicts left after resolution (empty when resolved).
    """

    trajectory: Trajectory
    nodes: list[str]
    hold_s: float
    rerouted: bool
    found: list[Conflict] = field(default_factory=list)
    remaining: list[Conflict] = field(default_factory=list)

    @property
    def resolved(self) -> bool:
        return not self.remaining


def alternative_paths(graph: WaypointGraph, a: str, b: str, count: int, max_ratio: float) -> list[list[str]]:
    """The shortest path from ``a`` to ``b`` followed by up to ``count`` alternatives.

    Each alternative is the shortest path once one edge of the shortest path is removed
    (the first step of Yen's algorithm), kept when no longer than ``max_ratio`` times it.
    """
    best = graph.path(a, b)
    out = [best]
    if len(best) < 2 or count <= 0:
        return out
    limit = graph.path_length(best) * max_ratio + 1e-9
    ia, ib = graph.index[a], graph.index[b]
    base = graph.adjacency.tolil()
    for u, v in itertools.pairwise(best):
        adj = base.copy()
        iu, iv = graph.index[u], graph.index[v]
        adj[iu, iv] = 0
        adj[iv, iu] = 0
        dist, pred = shortest_path(adj.tocsr(), method="D", directed=False, indices=ia, return_predecessors=True)
        if not np.isfinite(dist[ib]) or dist[ib] > limit:
            continue
        path = [ib]
        while path[-1] != ia:
            path.append(int(pred[path[-1]]))
        nodes = [graph.ids[k] for k in reversed(path)]
        if nodes not in out:
            out.append(nodes)
        if len(out) > count:
            break
    return out


def resolve(
    uav_id: str,
    start_node: str,
    goal_node: str,
    graph: WaypointGraph,
    speed: float,
    now: float,
    others: Sequence[Trajectory],
    cfg: ConflictConfig | None = None,
    *,
    start_dwell: float = 0.0,
    goal_dwell: float | None = None,
    priority: int = 0,
) -> Resolution:
    """Plan a conflict-free trajectory for a new assignment against the committed ones.

    Tries the shortest path and its alternatives at increasing take-off holds and keeps
    the conflict-free candidate that reaches the goal first. When none is conflict-free
    within ``cfg.max_hold_s``, returns the shortest path with the fewest conflicts and
    lists them in ``remaining``.
    """
    cfg = cfg or ConflictConfig()
    dwell = cfg.goal_dwell_s if goal_dwell is None else goal_dwell
    paths = alternative_paths(graph, start_node, goal_node, cfg.reroutes, cfg.max_reroute_ratio)
    base = [
        timed_path(uav_id, p, graph, speed, now, start_dwell=start_dwell, goal_dwell=dwell, priority=priority)
        for p in paths
    ]
    found = detect_all(base[0], others, cfg)
    if not found:
        return Resolution(base[0], paths[0], 0.0, False, [], [])
    best: tuple[float, int, float] | None = None
    steps = int(cfg.max_hold_s / cfg.hold_step_s) + 1
    for k, traj in enumerate(base):
        penalty = cfg.reroute_penalty_s if k > 0 else 0.0
        for s in range(steps):
            hold = s * cfg.hold_step_s
            if best is not None and traj.arrival + hold + penalty >= best[0]:
                break
            if not detect_all(traj.delayed(hold), others, cfg):
                best = (traj.arrival + hold + penalty, k, hold)
                break
    if best is None:
        fewest = min(
            (
                (detect_all(base[0].delayed(s * cfg.hold_step_s), others, cfg), s * cfg.hold_step_s)
                for s in range(steps)
            ),
            key=lambda cs: len(cs[0]),
        )
        return Resolution(base[0].delayed(fewest[1]), paths[0], fewest[1], False, found, fewest[0])
    _, k, hold = best
    return Resolution(base[k].delayed(hold), paths[k], hold, k > 0, found, [])
