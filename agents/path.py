"""Following an assigned node path one node at a time.

The server sends a path of graph nodes with positions; ``path[0]`` is where the UAV is.
:class:`PathFollower` keeps the current target node, decides when a node counts as reached
(a tighter radius for the goal than for intermediate nodes, which the UAV passes through),
and tells the safety layer how far the UAV may still run before it has to stop: the whole
remaining path while the route ahead is straight, only up to the next node before a sharp
turn (with a quadrotor's momentum, arriving at a corner at full speed means clipping it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class Waypoint:
    """One point of a path: a graph node id (``None`` for an off-graph point) and its position."""

    node: str | None
    position: tuple[float, float, float]


@dataclass(frozen=True)
class FollowConfig:
    """Reach tolerances.

    Attributes:
        goal_radius: horizontal distance at which the final node is reached, metres.
        pass_radius: horizontal distance at which an intermediate node is reached, metres.
        z_tolerance: altitude error allowed when reaching a node, metres.
        straight_angle: turns at a node below this angle (radians) are flown through at
            speed; sharper ones make the UAV slow down to the node first.
        carry_through: on a fly-through path (a mapping task: nothing to do at the node but
            pass it), the UAV may still be moving this far past the final node, metres, so
            it arrives at walking pace instead of braking to rest for a stop it does not need
            (the next assignment comes back within a tick of the ``reached`` report).
    """

    goal_radius: float = 0.25
    pass_radius: float = 0.4
    z_tolerance: float = 0.25
    straight_angle: float = math.radians(30.0)
    carry_through: float = 0.5


@dataclass(frozen=True)
class EdgeHeight:
    """The current edge at the UAV's horizontal projection onto it (:meth:`PathFollower.edge_at`).

    The graph checks each straight edge against every box with the airframe's radius, and no
    onboard sensor looks up (the scan is planar, the depth cameras look forward and down):
    the edge's height is as high as the UAV knows to be clear of a ceiling.

    Attributes:
        z: the edge's height at the projection, metres.
        grade: the edge's climb per horizontal metre toward the target (negative: a descent).
        direction: unit horizontal direction of the edge toward the target (zero for none).
    """

    z: float
    grade: float
    direction: NDArray[np.float64]


class PathFollower:
    """Progress along one path.

    Args:
        points: the path, start first.
        config: reach tolerances.
        start_index: the first point still to be reached (1 skips the start node the UAV is at).
        fly_through: the final node is passed like an intermediate one (``pass_radius``,
            ``carry_through``) instead of being a place to stop.
    """

    def __init__(
        self,
        points: list[Waypoint],
        config: FollowConfig | None = None,
        start_index: int = 1,
        fly_through: bool = False,
    ) -> None:
        if not points:
            raise ValueError("a path needs at least one point")
        self.points = points
        self.config = config or FollowConfig()
        self.fly_through = fly_through
        self.index = min(max(start_index, 0), len(points) - 1) if len(points) > 1 else 0
        self._pos = np.array([p.position for p in points], dtype=np.float64)
        self._done = False

    @property
    def target(self) -> Waypoint:
        return self.points[self.index]

    @property
    def goal(self) -> Waypoint:
        return self.points[-1]

    @property
    def on_final(self) -> bool:
        return self.index == len(self.points) - 1

    def target_position(self) -> NDArray[np.float64]:
        return self._pos[self.index].copy()

    def update(self, position: ArrayLike, above_tolerance: float | None = None) -> list[Waypoint]:
        """Advance past every point reached from ``position``; returns the points reached (in order).

        Args:
            position: the UAV's position, world ENU.
            above_tolerance: when given, a point up to this far *below* the UAV also counts
                as reached (the caller may not descend: the ledge rule holds its height),
                metres; below the point, ``z_tolerance`` still applies.
        """
        p = np.asarray(position, dtype=np.float64)
        reached: list[Waypoint] = []
        up = self.config.z_tolerance if above_tolerance is None else max(above_tolerance, self.config.z_tolerance)
        while not self._done:
            t = self._pos[self.index]
            radius = self.config.goal_radius if self.on_final and not self.fly_through else self.config.pass_radius
            horiz = float(np.linalg.norm(t[:2] - p[:2]))
            dz = float(p[2] - t[2])  # > 0: the UAV is above the point
            if horiz > radius or dz < -self.config.z_tolerance or dz > up:
                break
            reached.append(self.points[self.index])
            if self.on_final:
                self.index = len(self.points)  # done
                break
            self.index += 1
        if self.index >= len(self.points):
            self.index = len(self.points) - 1
            self._done = True
        return reached

    @property
    def done(self) -> bool:
        """True once the final point was reached."""
        return self._done

    def carrot(self, position: ArrayLike, lookahead: float, start: ArrayLike | None = None) -> NDArray[np.float64]:
        """Pure-pursuit aim point: ``lookahead`` metres along the current edge past the UAV's projection.

        The edge runs from the previous path point (or ``start`` for the first one) to the
        target node. Aiming along it, rather than straight at the node, pulls a UAV that
        drifted off the edge (momentum, avoidance) back onto it, and the graph's edges are
        the segments known to keep clear of every box.
        """
        ends = self._edge(start)
        b = self._pos[self.index]
        if ends is None:
            return b.copy()
        a, length = ends[0], ends[2]
        s = min(1.0, self._along(position, ends) + lookahead / length)
        return a + s * (b - a)

    def edge_at(self, position: ArrayLike, start: ArrayLike | None = None) -> EdgeHeight:
        """The current edge where the UAV projects onto it horizontally (see :class:`EdgeHeight`).

        Without a known edge start (the first point, no ``start``), or for a vertical edge,
        the whole column up to the higher end counts as the edge: its top is the height and
        the grade is 0.
        """
        ends = self._edge(start)
        b = self._pos[self.index]
        if ends is None:
            a = self._edge_start(start)
            return EdgeHeight(max(float(a[2]), float(b[2])), 0.0, np.zeros(2))
        a, ab, length = ends
        u = self._along(position, ends)
        return EdgeHeight(float(a[2] + u * ab[2]), float(ab[2]) / length, ab[:2] / length)

    def _edge_start(self, start: ArrayLike | None) -> NDArray[np.float64]:
        """The current edge's first end: the previous path point, else ``start``, else the target itself."""
        if self.index > 0:
            return self._pos[self.index - 1]
        if start is not None:
            return np.asarray(start, dtype=np.float64)
        return self._pos[self.index]

    def _edge(self, start: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
        """``(first end, end - first end, horizontal length)`` of the current edge; None when it has no length."""
        a = self._edge_start(start)
        ab = self._pos[self.index] - a
        length = float(np.linalg.norm(ab[:2]))
        return None if length < 1e-6 else (a, ab, length)

    @staticmethod
    def _along(position: ArrayLike, ends: tuple[NDArray[np.float64], NDArray[np.float64], float]) -> float:
        """Fraction of the edge at the UAV's horizontal projection onto it, clipped to [0, 1]."""
        a, ab, length = ends
        p = np.asarray(position, dtype=np.float64)
        return float(np.clip(np.dot(p[:2] - a[:2], ab[:2]) / (length * length), 0.0, 1.0))

    def stop_distance(self, position: ArrayLike) -> float:
        """Horizontal distance the UAV may still cover before it must be at rest, metres."""
        p = np.asarray(position, dtype=np.float64)
        d = float(np.linalg.norm(self._pos[self.index, :2] - p[:2]))
        i = self.index
        while i < len(self.points) - 1:
            a = self._pos[i, :2] - (p[:2] if i == self.index else self._pos[i - 1, :2])
            b = self._pos[i + 1, :2] - self._pos[i, :2]
            na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
            if na < 1e-6 or nb < 1e-6:
                i += 1
                continue
            turn = math.acos(float(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0)))
            if turn > self.config.straight_angle:
                break
            d += nb
            i += 1
        if self.fly_through and i == len(self.points) - 1:
            d += self.config.carry_through
        return d

    def remaining_length(self, position: ArrayLike) -> float:
        """Path length still to fly from ``position`` through the goal, metres."""
        p = np.asarray(position, dtype=np.float64)
        d = float(np.linalg.norm(self._pos[self.index] - p))
        if self.index < len(self.points) - 1:
            d += float(np.linalg.norm(np.diff(self._pos[self.index :], axis=0), axis=1).sum())
        return d
