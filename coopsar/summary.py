"""A human-readable summary of a scenario: geometry, team, graph and missions."""

from __future__ import annotations

from collections import Counter

import numpy as np

from coopsar.graph import WaypointGraph
from coopsar.scenario import DeliveryMission, MappingMission, Scenario


def summarise(s: Scenario) -> str:
    """Multi-line text describing ``s``, including graph cost figures."""
    g = WaypointGraph(s)
    lo, hi = np.array(s.arena.min), np.array(s.arena.max)
    kinds = Counter(b.kind for b in s.arena.boxes)
    node_kinds = Counter(n.kind for n in s.graph.nodes)
    lines = [
        f"scenario {s.name!r}",
        f"  arena {hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} x {hi[2] - lo[2]:.1f} m; boxes: "
        + ", ".join(f"{v} {k}" for k, v in sorted(kinds.items())),
        f"  UAVs ({len(s.uavs)}):",
    ]
    for u in s.uavs:
        p = u.home.position
        lines.append(
            f"    {u.id}: home ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) yaw {np.degrees(u.home.yaw):.0f} deg, "
            f"radius {u.radius:.2f} m, home node {g.home_node(u.id)}"
        )
    edge_src = "explicit" if s.graph.edges is not None else "line-of-sight"
    finite = g.dist[np.isfinite(g.dist)]
    lines.append(
        f"  graph: {len(g.ids)} nodes ("
        + ", ".join(f"{v} {k}" for k, v in sorted(node_kinds.items()))
        + f"), {len(g.edges)} {edge_src} edges at {g.clearance:.2f} m clearance, "
        f"longest shortest path {finite.max():.2f} m"
    )
    for m in s.missions:
        if isinstance(m, MappingMission):
            tasks = m.tasks or s.task_ids()
            lines.append(f"  mission {m.id!r} (mapping): {len(tasks)} task nodes, return home: {m.return_home}")
        elif isinstance(m, DeliveryMission):
            pts = ", ".join(
                f"{p.node} x{p.count} (land {p.landing_height:.1f} m, {p.land_duration_s:.0f} s)" for p in m.points
            )
            lines.append(
                f"  mission {m.id!r} (delivery): {m.total} deliveries to {pts}; "
                f"last {m.synchronised_final} synchronised"
            )
    if s.targets:
        lines.append("  targets: " + ", ".join(f"{t.id} ({t.kind})" for t in s.targets))
    return "\n".join(lines)
