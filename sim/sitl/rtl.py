"""The return-to-launch route of the SITL vehicle: straight home where clear, else the graph.

PX4's RTL (docs.px4.io, "Return Mode", multicopter): climb to a safe altitude, fly the
direct line home, descend and land. Outdoors "safe altitude" clears the obstacles; indoors
under a ceiling there is no such altitude, so this vehicle keeps its altitude and flies the
direct line only when that line is clear of the scenario's walls (swept by the airframe's
radius). Otherwise it flies the scenario's waypoint graph (:class:`coopsar.graph.WaypointGraph`,
the same collision-free edges the missions fly): to the nearest node it can see, along the
shortest path to the UAV's home node, then over the take-off point, where it lands.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsar.geometry import segment_clear
from coopsar.graph import NoPathError, WaypointGraph

F64 = NDArray[np.float64]


class ReturnPlanner:
    """Plans RTL routes for one UAV of a scenario.

    Args:
        graph: the scenario's waypoint graph (its boxes are the obstacles).
        uav_id: whose home node to return to.
        home: the take-off point (world ENU, on the floor).
        radius: the airframe's collision radius, m (straight lines are swept by it).
        min_height: lowest height above the take-off point at which to fly home, m.
    """

    def __init__(self, graph: WaypointGraph, uav_id: str, home: F64, radius: float, min_height: float = 0.5) -> None:
        self.graph = graph
        self.home = np.asarray(home, dtype=np.float64).copy()
        self.radius = radius
        self.min_height = min_height
        try:
            self.home_node: str | None = graph.home_node(uav_id)
        except LookupError:
            self.home_node = None

    def _clear(self, a: F64, b: F64) -> bool:
        return bool(segment_clear(a[None, :], b[None, :], self.graph.boxes, self.radius)[0])

    def plan(self, pos: F64) -> list[F64] | None:
        """Waypoints (world ENU) from ``pos`` to above the take-off point; ``None``: no clear route.

        The last waypoint is over the take-off point; the autopilot lands from there.
        """
        pos = np.asarray(pos, dtype=np.float64)
        z = max(float(pos[2]), float(self.home[2]) + self.min_height)
        above_home = np.array([self.home[0], self.home[1], z])
        start = np.array([pos[0], pos[1], z])
        if self._clear(pos, start) and self._clear(start, above_home):
            return [start, above_home] if abs(z - pos[2]) > 1e-3 else [above_home]
        return self._via_graph(pos)

    def _via_graph(self, pos: F64) -> list[F64] | None:
        g = self.graph
        if self.home_node is None or not g.ids:
            return None
        order = np.argsort(np.linalg.norm(g.positions - pos, axis=1))
        for i in order:
            node = g.ids[int(i)]
            if not self._clear(pos, g.positions[int(i)]):
                continue
            try:
                nodes = g.path(node, self.home_node)
            except NoPathError:
                continue
            route = [g.position(n).copy() for n in nodes]
            last = route[-1]
            above_home = np.array([self.home[0], self.home[1], max(float(last[2]), self.home[2] + self.min_height)])
            if not self._clear(last, above_home):
                continue
            return [*route, above_home]
        return None
