"""The waypoint graph drawn in viser: nodes coloured by state, edges, labels."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from web.scene.colors import NODE_STATE
from web.scene.config import SceneConfig

NodeClick = Callable[[str, viser.ClientHandle], None]

_KIND_SCALE = {"task": 1.0, "waypoint": 0.7, "home": 1.3, "delivery": 1.3}


@dataclass
class _NodeHandles:
    sphere: viser.IcosphereHandle
    label: viser.LabelHandle
    kind: str


class GraphView:
    """Nodes, edges and labels, updated in place when the graph or node states change.

    Args:
        scene: the viser scene to draw into.
        config: scene settings.
        on_click: called with the node id and the client when a node is clicked.
    """

    def __init__(self, scene: viser.SceneApi, config: SceneConfig, on_click: NodeClick | None = None) -> None:
        self._scene = scene
        self._config = config
        self._on_click = on_click
        self._nodes: dict[str, _NodeHandles] = {}
        self._edges: viser.LineSegmentsHandle | None = None
        self.states: dict[str, str] = {}
        self.positions: dict[str, tuple[float, float, float]] = {}

    def draw(self, scenario: Scenario, graph: WaypointGraph) -> None:
        """Bring the drawn graph in line with ``scenario`` (adds, moves, removes nodes)."""
        wanted = {n.id: n for n in scenario.graph.nodes}
        for node_id in list(self._nodes):
            h = self._nodes[node_id]
            if node_id not in wanted or wanted[node_id].kind != h.kind:
                h.sphere.remove()
                h.label.remove()
                del self._nodes[node_id]
        for node in scenario.graph.nodes:
            pos = tuple(float(v) for v in node.position)
            self.positions[node.id] = pos  # type: ignore[assignment]
            if node.id in self._nodes:
                self._nodes[node.id].sphere.position = pos
                self._nodes[node.id].label.position = (pos[0], pos[1], pos[2] + 0.25)
                continue
            self._add_node(node.id, node.kind, pos)  # type: ignore[arg-type]
        for gone in set(self.positions) - set(wanted):
            del self.positions[gone]
        self._draw_edges(graph)

    def _add_node(self, node_id: str, kind: str, pos: tuple[float, float, float]) -> None:
        color = NODE_STATE.get(self.states.get(node_id, "free"), NODE_STATE["free"])
        sphere = self._scene.add_icosphere(
            f"/graph/nodes/{node_id}",
            radius=self._config.node_radius * _KIND_SCALE.get(kind, 1.0),
            color=color,
            subdivisions=2,
            position=pos,
        )
        label = self._scene.add_label(
            f"/graph/labels/{node_id}",
            f"{node_id} ({kind})" if kind != "task" else node_id,
            position=(pos[0], pos[1], pos[2] + 0.25),
            font_screen_scale=0.8,
            anchor="bottom-center",
        )
        if self._on_click is not None:
            callback = self._on_click

            @sphere.on_click
            def _(event: viser.SceneNodePointerEvent[viser.IcosphereHandle], node_id: str = node_id) -> None:
                callback(node_id, event.client)

        self._nodes[node_id] = _NodeHandles(sphere, label, kind)

    def _draw_edges(self, graph: WaypointGraph) -> None:
        if self._edges is not None:
            self._edges.remove()
            self._edges = None
        if not graph.edges:
            return
        seg = np.array(
            [[graph.position(e.a), graph.position(e.b)] for e in graph.edges],
            dtype=np.float32,
        )
        self._edges = self._scene.add_line_segments("/graph/edges", seg, colors=(57, 73, 171), thickness=0.02)

    def set_states(self, states: dict[str, str]) -> None:
        """Recolour nodes: ``states`` maps node id to ``free``, ``assigned`` or ``visited``."""
        changed = {k: v for k, v in states.items() if self.states.get(k) != v}
        self.states.update(states)
        for node_id, state in changed.items():
            h = self._nodes.get(node_id)
            if h is not None:
                h.sphere.color = NODE_STATE.get(state, NODE_STATE["free"])

    @property
    def node_ids(self) -> list[str]:
        return list(self._nodes)
