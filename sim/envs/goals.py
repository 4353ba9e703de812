"""Spawn and goal sampling for the guidance envs (see :mod:`sim.envs.config`)."""

from __future__ import annotations

import hashlib

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import clearance
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from sim.dynamics import floor_heights
from sim.envs.config import GoalSequence, GraphWalk, RandomGoals
from sim.raycast import cast_rays
from sim.scene import SimScene

F64 = NDArray[np.float64]

_POOLS: dict[tuple[object, ...], tuple[F64, F64]] = {}
"""Start/goal pools per (scenario, source, radius, spawn height): envs of one process share them."""


class Episode:
    """One episode's plan: spawn pose and goals (``(G, 3)``)."""

    __slots__ = ("goals", "start", "yaw")

    def __init__(self, start: F64, yaw: float, goals: F64) -> None:
        self.start = start
        self.yaw = yaw
        self.goals = goals


class GoalSampler:
    """Draws :class:`Episode` plans from a goal source with a caller's generator.

    Args:
        scenario: the scenario.
        scene: its geometry.
        source: the goal source.
        radius: UAV collision radius.
        spawn_height: spawn height above the floor.
    """

    def __init__(
        self,
        scenario: Scenario,
        scene: SimScene,
        source: RandomGoals | GoalSequence | GraphWalk,
        radius: float,
        spawn_height: float,
    ) -> None:
        self.scene = scene
        self.source = source
        self.radius = radius
        self.spawn_height = spawn_height
        self._pool: tuple[F64, F64] | None = None
        self._graph: WaypointGraph | None = None
        if isinstance(source, RandomGoals):
            key = (hashlib.sha1(scenario.model_dump_json().encode()).hexdigest(), source, radius, spawn_height)
            if key not in _POOLS:
                _POOLS[key] = _pair_pool(scene, source, radius, spawn_height)
            self._pool = _POOLS[key]
        elif isinstance(source, GraphWalk):
            self._graph = WaypointGraph(scenario)
            nbrs: list[list[int]] = [[] for _ in self._graph.ids]
            for e in self._graph.edges:
                i, j = self._graph.index[e.a], self._graph.index[e.b]
                nbrs[i].append(j)
                nbrs[j].append(i)
            self._nbrs = nbrs
            self._starts = [i for i, n in enumerate(nbrs) if n]
            if not self._starts:
                raise ValueError("GraphWalk needs a graph with at least one edge")

    def sample(self, rng: np.random.Generator) -> Episode:
        src = self.source
        if isinstance(src, RandomGoals):
            assert self._pool is not None
            starts, goals = self._pool
            k = int(rng.integers(starts.shape[0]))
            return Episode(starts[k].copy(), float(rng.uniform(-np.pi, np.pi)), goals[k : k + 1].copy())
        if isinstance(src, GoalSequence):
            start = np.array(src.start, dtype=np.float64)
            yaw = float(rng.uniform(-np.pi, np.pi)) if src.start_yaw is None else float(src.start_yaw)
            return Episode(self._spawn(start), yaw, np.array(src.goals, dtype=np.float64).reshape(-1, 3))
        assert self._graph is not None
        cur = int(self._starts[int(rng.integers(len(self._starts)))])
        start_node = cur
        prev = -1
        path = []
        for _ in range(src.n_goals):
            options = self._nbrs[cur]
            if src.no_backtrack and len(options) > 1:
                options = [o for o in options if o != prev]
            nxt = int(options[int(rng.integers(len(options)))])
            path.append(nxt)
            prev, cur = cur, nxt
        start = self._graph.positions[start_node]
        return Episode(
            self._spawn(start, below=True), float(rng.uniform(-np.pi, np.pi)), self._graph.positions[path].copy()
        )

    def _spawn(self, p: F64, below: bool = False) -> F64:
        """``spawn_height`` above the floor under ``p``: the floor below a node (``below``: a
        node under a mezzanine spawns over the ground) or the floor seen from above."""
        f = floor_heights(p[None] if below else p[None, :2], self.scene)[0]
        return np.array([p[0], p[1], f + self.spawn_height])


def _segments_clear(a: F64, b: F64, scene: SimScene, need: float) -> NDArray[np.bool_]:
    """Conservative swept-sphere test: the segment misses every box grown by ``need`` on each side.

    The grown box contains the sphere-swept (rounded) box, so a miss guarantees the
    clearance ``coopsar.geometry.segment_clear`` asks for; near box corners it rejects some
    segments that would pass, which only thins the pool. One numba ray cast per segment.
    """
    d = b - a
    length = np.linalg.norm(d, axis=1)
    dirs = d / np.maximum(length, 1e-12)[:, None]
    r = cast_rays(a, dirs, scene.lo - need, scene.hi + need)
    return r > length


def _pair_pool(scene: SimScene, src: RandomGoals, radius: float, spawn_height: float) -> tuple[F64, F64]:
    """Precompute ``pool_size`` (start, goal) pairs in free space with a clear straight segment."""
    rng = np.random.default_rng(src.pool_seed)
    need = radius + src.margin
    lo = scene.bounds_lo[:2] + need
    hi = scene.bounds_hi[:2] - need
    starts_out: list[F64] = []
    goals_out: list[F64] = []
    have = 0
    for _ in range(200):
        m = 4 * src.pool_size
        s_xy = rng.uniform(lo, hi, (m, 2))
        g_xy = rng.uniform(lo, hi, (m, 2))
        s = np.column_stack([s_xy, floor_heights(s_xy, scene) + spawn_height])
        g = np.column_stack([g_xy, floor_heights(g_xy, scene) + rng.uniform(*src.goal_height, m)])
        d = np.linalg.norm(g - s, axis=1)
        ok = (d >= src.min_distance) & (d <= src.max_distance) & (s[:, 2] < scene.bounds_hi[2] - need)
        ok &= g[:, 2] < scene.bounds_hi[2] - need
        ok &= clearance(s, scene.boxes) > need
        ok &= clearance(g, scene.boxes) > need
        idx = np.flatnonzero(ok)
        if idx.size:
            idx = idx[_segments_clear(s[idx], g[idx], scene, need)]
        starts_out.append(s[idx])
        goals_out.append(g[idx])
        have += idx.size
        if have >= src.pool_size:
            break
    if have == 0:
        raise ValueError("RandomGoals found no reachable start/goal pair in this scenario; relax the distances")
    return np.concatenate(starts_out)[: src.pool_size], np.concatenate(goals_out)[: src.pool_size]
