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
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import shortest_path

from coopsar.costs import CostModel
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
    reroutes: int = 3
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

    @cached_property
    def _packed(self) -> _Arrays:
        """The numpy form the checks use (:func:`_arrays`), built once per trajectory.

        Kept on the (immutable) trajectory itself: a module-wide cache keyed by ``id`` had to
        be cleared when full, and a mission start, which plans every parked UAV's stay anew
        for each of 50 resolutions, filled it every few dozen of them.
        """
        return _build_arrays(self)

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
    costs: CostModel | None = None,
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
        costs: the cost model that times each segment (:meth:`CostModel.flight_times`):
            None or ``distance`` flies the straight segment at ``speed``; ``time`` flies the
            horizontal part at ``speed`` and the vertical part at the climb limit.
    """
    if not nodes:
        raise ValueError("a trajectory needs at least one node")
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    timed = costs is not None and costs.kind == "time"

    def pos(n: str) -> tuple[float, float, float]:
        p = position.position(n) if isinstance(position, WaypointGraph) else position[n]
        return (float(p[0]), float(p[1]), float(p[2]))

    points = [pos(n) for n in nodes]
    if len(points) == 1:
        legs: list[float] = []  # a UAV staying put (every parked UAV at a mission start)
    elif timed:
        legs = [float(x) for x in costs.flight_times(points, speed)]  # type: ignore[union-attr]
    else:
        legs = [math.dist(a, b) / speed for a, b in itertools.pairwise(points)]
    visits: list[Visit] = []
    t = start
    for i, (n, p) in enumerate(zip(nodes, points, strict=True)):
        if i > 0:
            t += legs[i - 1]
        dwell = start_dwell if i == 0 else 0.0
        if i == len(nodes) - 1:
            dwell += goal_dwell
        visits.append(Visit(n, p, t, t + dwell))
        t += dwell
    return Trajectory(uav_id, tuple(visits), priority)


def _overlap(a0: float, a1: float, b0: float, b1: float) -> tuple[float, float] | None:
    lo, hi = max(a0, b0), min(a1, b1)
    return (lo, hi) if lo <= hi else None


@dataclass(frozen=True)
class _Arrays:
    pos: NDArray[np.float64]
    arrive: NDArray[np.float64]
    leave: NDArray[np.float64]
    t0: NDArray[np.float64]
    t1: NDArray[np.float64]
    p0: NDArray[np.float64]
    p1: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    edges: dict[tuple[str, str], list[int]]


def _arrays(t: Trajectory) -> _Arrays:
    return t._packed


def _build_arrays(t: Trajectory) -> _Arrays:
    if len(t.visits) == 1:
        return _parked_arrays(t.visits[0])
    pos = np.array([v.position for v in t.visits], dtype=np.float64)
    pieces = t.pieces()
    t0 = np.array([p[0] for p in pieces])
    t1 = np.array([p[1] for p in pieces])
    p0 = np.array([p[2] for p in pieces]).reshape(-1, 3)
    p1 = np.array([p[3] for p in pieces]).reshape(-1, 3)
    edges: dict[tuple[str, str], list[int]] = {}
    for i in range(len(t.visits) - 1):
        u, w = t.visits[i].node, t.visits[i + 1].node
        if u != w:
            edges.setdefault((u, w), []).append(i)
    return _Arrays(
        pos,
        np.array([v.arrive for v in t.visits]),
        np.array([v.leave for v in t.visits]),
        t0,
        t1,
        p0,
        p1,
        pos.min(axis=0),
        pos.max(axis=0),
        edges,
    )


def _parked_arrays(v: Visit) -> _Arrays:
    """:func:`_build_arrays` of a one-visit trajectory (a UAV staying at its node), directly:
    the same values, without the per-piece lists (a mission start builds thousands)."""
    pos = np.array([v.position], dtype=np.float64)
    arrive, leave = np.array([v.arrive]), np.array([v.leave])
    if v.leave > v.arrive:
        t0, t1, p0 = arrive, leave, pos
    else:
        t0, t1, p0 = np.empty(0), np.empty(0), np.empty((0, 3))
    return _Arrays(pos, arrive, leave, t0, t1, p0, p0, pos[0], pos[0], {})


def _held_arrays(base: _Arrays, holds: Sequence[float]) -> list[_Arrays]:
    """The arrays of ``traj.delayed(h)`` for each hold, from the arrays of ``traj`` by shifting.

    Exactly the values :meth:`Trajectory.delayed` followed by :func:`_arrays` would give (the
    same float additions), without building a trajectory per hold: at a mission start every
    waiting UAV is resolved against all the others at ~25 holds, and building those
    trajectories was the largest share of the server's event-loop time under
    ``coopsar bench server``.
    """
    out = []
    dwell_first = bool(base.leave[0] > base.arrive[0])
    for h in holds:
        if h <= 0:
            out.append(base)
            continue
        arrive = base.arrive + h
        arrive[0] = base.arrive[0]
        leave = base.leave + h
        if dwell_first:
            t0 = base.t0 + h
            t0[0] = base.t0[0]
            t1, p0, p1 = base.t1 + h, base.p0, base.p1
        else:
            t0 = np.concatenate([base.arrive[:1], base.t0 + h])
            t1 = np.concatenate([leave[:1], base.t1 + h])
            p0 = np.concatenate([base.pos[:1], base.p0])
            p1 = np.concatenate([base.pos[:1], base.p1])
        out.append(_Arrays(base.pos, arrive, leave, t0, t1, p0, p1, base.lo, base.hi, base.edges))
    return out


def _separation(a: _Arrays, b: _Arrays, reach: float | None = None) -> tuple[float, float] | None:
    """Closest approach ``(distance, time)`` of two piecewise-linear motions, over common times.

    With ``reach``, pieces whose bounding boxes are farther apart than it are skipped (and
    None means nothing came within ``reach``).
    """
    lo = np.maximum(a.t0[:, None], b.t0[None, :])
    hi = np.minimum(a.t1[:, None], b.t1[None, :])
    ok = lo <= hi
    if not ok.any():
        return None
    if reach is not None:
        alo, ahi = np.minimum(a.p0, a.p1), np.maximum(a.p0, a.p1)
        blo, bhi = np.minimum(b.p0, b.p1), np.maximum(b.p0, b.p1)
        gap = np.maximum(np.maximum(alo[:, None, :] - bhi[None, :, :], blo[None, :, :] - ahi[:, None, :]), 0.0)
        ok &= np.einsum("ijk,ijk->ij", gap, gap) < reach * reach
        if not ok.any():
            return None

    def at(t0: NDArray, t1: NDArray, p0: NDArray, p1: NDArray, t: NDArray) -> NDArray:
        span = t1 - t0
        frac = np.where(span > 0, (t - t0) / np.where(span > 0, span, 1.0), 0.0)
        return p0 + (p1 - p0) * frac[..., None]

    ia, ib = np.nonzero(ok)
    tl, th = lo[ia, ib], hi[ia, ib]
    ra0 = at(a.t0[ia], a.t1[ia], a.p0[ia], a.p1[ia], tl) - at(b.t0[ib], b.t1[ib], b.p0[ib], b.p1[ib], tl)
    ra1 = at(a.t0[ia], a.t1[ia], a.p0[ia], a.p1[ia], th) - at(b.t0[ib], b.t1[ib], b.p0[ib], b.p1[ib], th)
    rv = ra1 - ra0
    vv = np.einsum("ij,ij->i", rv, rv)
    s = np.where(vv > 1e-12, np.clip(-np.einsum("ij,ij->i", ra0, rv) / np.where(vv > 1e-12, vv, 1.0), 0, 1), 0.0)
    d = np.linalg.norm(ra0 + rv * s[:, None], axis=1)
    k = int(np.argmin(d))
    return float(d[k]), float(tl[k] + s[k] * (th[k] - tl[k]))


def _apart(a: Trajectory, b: Trajectory, aa: _Arrays, bb: _Arrays, cfg: ConflictConfig) -> bool:
    """Cheap proof of no conflict: disjoint time spans or bounding boxes far apart."""
    m = cfg.time_margin_s + cfg.following_headway_s
    if a.start - m > b.end or b.start - m > a.end:
        return True
    gap = np.maximum(np.maximum(aa.lo - bb.hi, bb.lo - aa.hi), 0.0)
    return float(np.linalg.norm(gap)) > max(cfg.vertex_radius, cfg.min_separation)


def detect(a: Trajectory, b: Trajectory, cfg: ConflictConfig | None = None, first_only: bool = False) -> list[Conflict]:
    """All conflicts between two trajectories (vertex per node pair, edge per edge, one separation).

    Args:
        first_only: stop at the first conflict found (enough to reject a candidate).
    """
    cfg = cfg or ConflictConfig()
    aa, bb = _arrays(a), _arrays(b)
    if _apart(a, b, aa, bb, cfg):
        return []
    out: list[Conflict] = []
    m = cfg.time_margin_s
    dist = np.linalg.norm(aa.pos[:, None, :] - bb.pos[None, :, :], axis=2)
    start = np.maximum(aa.arrive[:, None] - m, bb.arrive[None, :] - m)
    together = start <= np.minimum(aa.leave[:, None] + m, bb.leave[None, :] + m)
    for i, j in zip(*np.nonzero((dist <= cfg.vertex_radius) & together), strict=True):
        va, vb = a.visits[i], b.visits[j]
        where = va.node if va.node == vb.node else f"{va.node}~{vb.node}"
        out.append(Conflict("vertex", a.uav_id, b.uav_id, float(start[i, j]), float(dist[i, j]), where))
        if first_only:
            return out
    for (u, w), idx in aa.edges.items():
        for i in idx:
            ua, wa = a.visits[i], a.visits[i + 1]
            for j in bb.edges.get((w, u), []):
                ub, wb = b.visits[j], b.visits[j + 1]
                ov = _overlap(ua.leave, wa.arrive, ub.leave, wb.arrive)
                if ov is not None:
                    out.append(Conflict("edge_head_on", a.uav_id, b.uav_id, ov[0], 0.0, f"{u}-{w}"))
            for j in bb.edges.get((u, w), []):
                ub, wb = b.visits[j], b.visits[j + 1]
                gap = abs(ua.leave - ub.leave)
                overlap = _overlap(ua.leave, wa.arrive, ub.leave, wb.arrive) is not None
                overtakes = (ua.leave - ub.leave) * (wa.arrive - wb.arrive) <= 0
                if gap < cfg.following_headway_s or (overlap and overtakes):
                    out.append(Conflict("edge_following", a.uav_id, b.uav_id, max(ua.leave, ub.leave), gap, f"{u}-{w}"))
            if first_only and out:
                return out
    best = _separation(aa, bb, cfg.min_separation)
    if best is not None and best[0] < cfg.min_separation:
        where = "({:.1f}, {:.1f}, {:.1f})".format(*a.position_at(best[1]))
        out.append(Conflict("separation", a.uav_id, b.uav_id, best[1], best[0], where))
    return out


def _near(
    others: Sequence[Trajectory], cfg: ConflictConfig, near_lo: NDArray, near_hi: NDArray, t0: float
) -> list[tuple[Trajectory, _Arrays]]:
    """The trajectories (with their arrays) that can conflict with a motion inside the box
    ``near_lo..near_hi`` from ``t0``: not over before it, and their own box within reach.
    One numpy pass over all of them (a 50-UAV mission start runs this 2,500 times)."""
    if not others:
        return []
    arrs = [_arrays(o) for o in others]
    ends = np.array([o.end for o in others])
    lo, hi = np.array([a.lo for a in arrs]), np.array([a.hi for a in arrs])
    gap = np.maximum(np.maximum(lo - near_hi, near_lo - hi), 0.0)
    reach = max(cfg.vertex_radius, cfg.min_separation)
    live = ends + cfg.time_margin_s + cfg.following_headway_s >= t0
    close = np.sqrt(np.einsum("ij,ij->i", gap, gap)) <= reach
    return [(others[i], arrs[i]) for i in np.flatnonzero(live & close)]


class _Pack:
    """Every committed trajectory's arrays stacked, so one candidate is checked against all at once."""

    def __init__(
        self, others: Sequence[Trajectory], cfg: ConflictConfig, near_lo: NDArray, near_hi: NDArray, t0: float
    ):
        keep = _near(others, cfg, near_lo, near_hi, t0)
        self.empty = not keep
        self.trajectories = [o for o, _ in keep]
        if self.empty:
            return
        self.pos = np.concatenate([a.pos for _, a in keep])
        self.arrive = np.concatenate([a.arrive for _, a in keep])
        self.leave = np.concatenate([a.leave for _, a in keep])
        self.t0 = np.concatenate([a.t0 for _, a in keep])
        self.t1 = np.concatenate([a.t1 for _, a in keep])
        self.p0 = np.concatenate([a.p0 for _, a in keep])
        self.p1 = np.concatenate([a.p1 for _, a in keep])
        self.edges: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for o, a in keep:
            for e, idx in a.edges.items():
                self.edges.setdefault(e, []).extend((o.visits[i].leave, o.visits[i + 1].arrive) for i in idx)

    def hit(self, cand: Trajectory, cfg: ConflictConfig) -> bool:
        """Whether one candidate conflicts with any packed trajectory."""
        return bool(self.hits([cand], cfg)[0])

    def hits(self, cands: Sequence[Trajectory], cfg: ConflictConfig) -> NDArray[np.bool_]:
        """For each candidate (e.g. one path at every hold tried), whether it conflicts: one numpy pass."""
        if self.empty or not cands:
            return np.zeros(len(cands), dtype=bool)
        return self.hits_arrays([_arrays(c) for c in cands], cfg)

    def hits_arrays(self, arrs: Sequence[_Arrays], cfg: ConflictConfig) -> NDArray[np.bool_]:
        """:meth:`hits` on the candidates' arrays (see :func:`_held_arrays`)."""
        out = np.zeros(len(arrs), dtype=bool)
        if self.empty or not arrs:
            return out
        m = cfg.time_margin_s
        pos = np.concatenate([a.pos for a in arrs])
        arrive = np.concatenate([a.arrive for a in arrs])
        leave = np.concatenate([a.leave for a in arrs])
        vgroup = np.repeat(np.arange(len(arrs)), [len(a.pos) for a in arrs])
        near = np.einsum("ijk,ijk->ij", d := pos[:, None, :] - self.pos[None, :, :], d) <= cfg.vertex_radius**2
        if near.any():
            together = (
                np.maximum(arrive[:, None], self.arrive[None, :]) - m
                <= np.minimum(leave[:, None], self.leave[None, :]) + m
            )
            out[vgroup[(near & together).any(axis=1)]] = True
        for g, a in enumerate(arrs):
            if not out[g] and self._edge_hit(a, cfg):
                out[g] = True
        todo = np.flatnonzero(~out)
        if len(todo) == 0:
            return out
        t0 = np.concatenate([arrs[g].t0 for g in todo])
        t1 = np.concatenate([arrs[g].t1 for g in todo])
        p0 = np.concatenate([arrs[g].p0 for g in todo])
        p1 = np.concatenate([arrs[g].p1 for g in todo])
        pgroup = np.repeat(todo, [len(arrs[g].t0) for g in todo])
        ia, d = _pair_distances(t0, t1, p0, p1, self.t0, self.t1, self.p0, self.p1, cfg.min_separation)
        out[pgroup[ia[d < cfg.min_separation]]] = True
        return out

    def _edge_hit(self, a: _Arrays, cfg: ConflictConfig) -> bool:
        if not self.edges:
            return False
        for (u, w), idx in a.edges.items():
            if (w, u) not in self.edges and (u, w) not in self.edges:
                continue
            for i in idx:
                leave, arrive = float(a.leave[i]), float(a.arrive[i + 1])
                for ol, oa in self.edges.get((w, u), ()):
                    if _overlap(leave, arrive, ol, oa) is not None:
                        return True
                for ol, oa in self.edges.get((u, w), ()):
                    overlap = _overlap(leave, arrive, ol, oa) is not None
                    if abs(leave - ol) < cfg.following_headway_s or (overlap and (leave - ol) * (arrive - oa) <= 0):
                        return True
        return False


def _pair_distances(
    at0: NDArray,
    at1: NDArray,
    ap0: NDArray,
    ap1: NDArray,
    bt0: NDArray,
    bt1: NDArray,
    bp0: NDArray,
    bp1: NDArray,
    reach: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Closest approach of every pair of pieces flown at common times whose boxes are within ``reach``.

    Returns:
        ``(ia, d)``: the index of the first-set piece of each such pair and the distance.
    """
    lo = np.maximum(at0[:, None], bt0[None, :])
    hi = np.minimum(at1[:, None], bt1[None, :])
    ok = lo <= hi
    alo, ahi = np.minimum(ap0, ap1), np.maximum(ap0, ap1)
    blo, bhi = np.minimum(bp0, bp1), np.maximum(bp0, bp1)
    gap = np.maximum(np.maximum(alo[:, None, :] - bhi[None, :, :], blo[None, :, :] - ahi[:, None, :]), 0.0)
    ok &= np.einsum("ijk,ijk->ij", gap, gap) < reach * reach
    ia, ib = np.nonzero(ok)
    if len(ia) == 0:
        return ia, np.zeros(0)
    tl, th = lo[ia, ib], hi[ia, ib]

    def at(t0: NDArray, t1: NDArray, p0: NDArray, p1: NDArray, t: NDArray) -> NDArray:
        span = t1 - t0
        frac = np.where(span > 0, (t - t0) / np.where(span > 0, span, 1.0), 0.0)
        return p0 + (p1 - p0) * frac[:, None]

    a_t0, a_t1, a_p0, a_p1 = at0[ia], at1[ia], ap0[ia], ap1[ia]
    b_t0, b_t1, b_p0, b_p1 = bt0[ib], bt1[ib], bp0[ib], bp1[ib]
    r0 = at(a_t0, a_t1, a_p0, a_p1, tl) - at(b_t0, b_t1, b_p0, b_p1, tl)
    rv = at(a_t0, a_t1, a_p0, a_p1, th) - at(b_t0, b_t1, b_p0, b_p1, th) - r0
    vv = np.einsum("ij,ij->i", rv, rv)
    safe = np.where(vv > 1e-12, vv, 1.0)
    s = np.where(vv > 1e-12, np.clip(-np.einsum("ij,ij->i", r0, rv) / safe, 0.0, 1.0), 0.0)
    return ia, np.linalg.norm(r0 + rv * s[:, None], axis=1)


@dataclass
class Resolution:
    """Outcome of :func:`resolve`.

    Attributes:
        trajectory: the trajectory to fly (possibly delayed and/or rerouted).
        nodes: its node path.
        hold_s: take-off delay added at the start node.
        rerouted: True when the node path differs from the shortest one.
        found: conflicts the shortest, undelayed path would have had (the first found with each UAV).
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


_ALTERNATIVES: weakref.WeakKeyDictionary[WaypointGraph, dict[tuple[str, str, int, float], list[list[str]]]] = (
    weakref.WeakKeyDictionary()
)
"""alternative_paths per graph object (a graph is never changed once built; a copy with
edges removed, ``gcs.mission.blocked.without_edges``, is another object with its own)."""

_ALTERNATIVES_PER_GRAPH = 4096


def alternative_paths(graph: WaypointGraph, a: str, b: str, count: int, max_ratio: float) -> list[list[str]]:
    """The shortest path from ``a`` to ``b`` followed by up to ``count`` alternatives.

    Each alternative is the shortest path once one edge of the shortest path is removed
    (the first step of Yen's algorithm), kept when no longer than ``max_ratio`` times it.
    Cached per graph: a conflicting request asks for the same pairs again and again, and
    each alternative is a Dijkstra on a copy of the adjacency (on the server's event loop).
    """
    cache = _ALTERNATIVES.setdefault(graph, {})
    key = (a, b, count, max_ratio)
    hit = cache.get(key)
    if hit is None:
        if len(cache) >= _ALTERNATIVES_PER_GRAPH:
            cache.clear()
        hit = cache[key] = _alternative_paths(graph, a, b, count, max_ratio)
    return [list(p) for p in hit]


def _alternative_paths(graph: WaypointGraph, a: str, b: str, count: int, max_ratio: float) -> list[list[str]]:
    best = graph.path(a, b)
    out = [best]
    if len(best) < 2 or count <= 0:
        return out
    limit = graph.path_length(best) * max_ratio + 1e-9
    ia, ib = graph.index[a], graph.index[b]
    csr = graph.adjacency.tocsr()
    for u, v in itertools.pairwise(best):
        adj = csr.copy()
        for r, c in ((graph.index[u], graph.index[v]), (graph.index[v], graph.index[u])):
            lo, hi = adj.indptr[r], adj.indptr[r + 1]
            adj.data[lo:hi][adj.indices[lo:hi] == c] = 0.0
        adj.eliminate_zeros()
        dist, pred = shortest_path(adj, method="D", directed=False, indices=ia, return_predecessors=True)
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


def hold_schedule(cfg: ConflictConfig) -> list[float]:
    """Take-off holds tried, finest first: every step up to 10 steps, then growing by a third."""
    out, h = [], 0.0
    while h <= cfg.max_hold_s + 1e-9:
        out.append(round(h, 6))
        h += cfg.hold_step_s if h < 10 * cfg.hold_step_s else max(cfg.hold_step_s, round(h / 3.0))
    if out[-1] < cfg.max_hold_s:
        out.append(cfg.max_hold_s)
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
    costs: CostModel | None = None,
    preferred: Sequence[str] | None = None,
) -> Resolution:
    """Plan a conflict-free trajectory for a new assignment against the committed ones.

    Tries the shortest path and its alternatives at increasing take-off holds and keeps
    the conflict-free candidate that reaches the goal first. When none is conflict-free
    within ``cfg.max_hold_s``, returns the shortest path without a hold and lists its
    conflicts in ``remaining`` (the caller reports them as unresolved).

    ``costs`` times the trajectories (see :func:`timed_path`); ``preferred`` is the path to
    try first instead of the shortest in metres (the mission passes the cheapest path in
    time under the ``time`` model), the metre alternatives following it.
    """
    cfg = cfg or ConflictConfig()
    dwell = cfg.goal_dwell_s if goal_dwell is None else goal_dwell

    def plan(nodes: list[str]) -> Trajectory:
        return timed_path(
            uav_id, nodes, graph, speed, now, start_dwell=start_dwell, goal_dwell=dwell, priority=priority, costs=costs
        )

    shortest = list(preferred) if preferred else graph.path(start_node, goal_node)
    first = plan(shortest)
    others = [o for o in others if o.uav_id != uav_id]
    near = _Pack(others, cfg, _arrays(first).lo, _arrays(first).hi, now)
    if not near.hit(first, cfg):
        return Resolution(first, shortest, 0.0, False, [], [])
    paths = alternative_paths(graph, start_node, goal_node, cfg.reroutes, cfg.max_reroute_ratio)
    paths = [shortest, *[p for p in paths if p != shortest]][: cfg.reroutes + 1]
    base = [first, *(plan(p) for p in paths[1:])]
    lo = np.min([_arrays(t).lo for t in base], axis=0)
    hi = np.max([_arrays(t).hi for t in base], axis=0)
    pack = _Pack(others, cfg, lo, hi, now)
    others = pack.trajectories
    found = [c for o in others for c in detect(base[0], o, cfg, first_only=True)]
    best: tuple[float, int, float] | None = None
    holds = hold_schedule(cfg)
    for k, traj in enumerate(base):
        penalty = cfg.reroute_penalty_s if k > 0 else 0.0
        tried = [h for h in holds if best is None or traj.arrival + h + penalty < best[0]]
        if not tried:
            continue
        hit = pack.hits_arrays(_held_arrays(_arrays(traj), tried), cfg)
        free = np.flatnonzero(~hit)
        if len(free):
            hold = tried[int(free[0])]
            best = (traj.arrival + hold + penalty, k, hold)
    if best is None:
        return Resolution(base[0], paths[0], 0.0, False, found, list(found))
    _, k, hold = best
    return Resolution(base[k].delayed(hold), paths[k], hold, k > 0, found, [])
