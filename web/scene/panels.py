"""Per-client GUI panels: the graph editor (operators only) and map inspection (everyone).

Each browser tab connected to the scene gets its own panels, so selections, gizmos and the
inspected map belong to that tab. Edits themselves go to the shared :class:`GraphEditor`
and so reach every open client.
"""

from __future__ import annotations

import html
import logging
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser

from web.scene.edits import (
    NODE_KINDS,
    AddNode,
    Connect,
    DeleteNode,
    Disconnect,
    EditRefused,
    EditResult,
    GraphEdit,
    MoveNode,
    SetKind,
)
from web.scene.map_view import MapView, frame_camera
from web.scene.picking import pick_floor
from web.scene.ply import ply_bytes

if TYPE_CHECKING:
    from coopsar.graph import WaypointGraph
    from web.scene.config import SceneConfig
    from web.scene.editor import GraphEditor
    from web.scene.graph_view import GraphView
    from web.scene.map_view import MissionMap

log = logging.getLogger(__name__)


class SceneOwner(Protocol):
    """What a panel needs of the scene server that owns it (:class:`web.scene.server.SceneServer`).

    A protocol rather than the server class, so the server can import the panels without
    the panels importing the server.
    """

    config: SceneConfig
    editor: GraphEditor
    graph: WaypointGraph
    graph_view: GraphView

    def apply_edit(self, edit: GraphEdit, source: str = "scene") -> EditResult: ...

    def undo(self) -> None: ...

    def save(self, name: str | None = None) -> Path: ...

    def completed_missions(self) -> list[str]: ...

    def load_map(self, mission_id: str) -> MissionMap: ...


def _ray_passes_node(
    origin: np.ndarray, direction: np.ndarray, positions: dict[str, tuple[float, float, float]], radius: float
) -> str | None:
    """The node a click ray passes within ``radius`` of (nearest to the camera), if any."""
    if not positions:
        return None
    d = direction / max(float(np.linalg.norm(direction)), 1e-12)
    ids = list(positions)
    p = np.array([positions[i] for i in ids]) - origin
    t = p @ d
    perp = np.linalg.norm(p - t[:, None] * d, axis=1)
    ok = (t > 0) & (perp <= radius)
    if not ok.any():
        return None
    return ids[int(np.argmin(np.where(ok, t, np.inf)))]


class EditorPanel:
    """The graph-editor controls of one operator client.

    Args:
        client: the viser client.
        owner: the scene server holding the shared editor and views.
    """

    def __init__(self, client: viser.ClientHandle, owner: SceneOwner) -> None:
        self.client = client
        self.owner = owner
        self.selected: str | None = None
        self._gizmo: viser.TransformControlsHandle | None = None
        gui = client.gui
        with gui.add_folder("Graph editor", order=10):
            self.status = gui.add_markdown("Click a node to select it.")
            self.add_mode = gui.add_checkbox("Add node on click", initial_value=False, hint="Click the floor")
            self.new_kind = gui.add_dropdown("New node kind", NODE_KINDS, initial_value="waypoint")
            self.selected_text = gui.add_text("Selected node", "", disabled=True)
            self.kind = gui.add_dropdown("Node kind", NODE_KINDS, initial_value="waypoint")
            self.set_kind_btn = gui.add_button("Set kind")
            self.delete_btn = gui.add_button("Delete node", color="red")
            self.other = gui.add_text("Edge to node", "", hint="Id of the other end")
            self.link_mode = gui.add_checkbox(
                "Link on click", initial_value=False, hint="Click a node to toggle an edge"
            )
            self.connect_btn = gui.add_button("Connect")
            self.disconnect_btn = gui.add_button("Disconnect")
            self.undo_btn = gui.add_button("Undo")
            self.save_btn = gui.add_button("Save scenario")
            self.save_name = gui.add_text("Save as", "", hint="new-name.json")
            self.save_as_btn = gui.add_button("Save as new file")
        self.set_kind_btn.on_click(lambda _: self._with_selected(lambda n: SetKind(n, self.kind.value)))
        self.delete_btn.on_click(lambda _: self._with_selected(DeleteNode))
        self.connect_btn.on_click(lambda _: self._edge(Connect))
        self.disconnect_btn.on_click(lambda _: self._edge(Disconnect))
        self.undo_btn.on_click(lambda _: self._undo())
        self.save_btn.on_click(lambda _: self._save(None))
        self.save_as_btn.on_click(lambda _: self._save(self.save_name.value))
        client.scene.on_click()(self._scene_click)

    # -- reporting -------------------------------------------------------------------
    def say(self, text: str, error: bool = False) -> None:
        """Show a status line (and, for errors, a red notification) in this client."""
        safe = html.escape(text)
        self.status.content = f'<span style="color:#c62828">**Refused:** {safe}</span>' if error else safe
        if error:
            self.client.add_notification("Edit refused", text, color="red", auto_close_seconds=10.0)

    def _run(self, edit: GraphEdit) -> EditResult | None:
        try:
            result = self.owner.apply_edit(edit, source=f"viser client {self.client.client_id}")
        except EditRefused as exc:
            self.say(exc.reason, error=True)
            return None
        self.say(result.summary)
        return result

    # -- interactions ----------------------------------------------------------------
    def node_clicked(self, node_id: str) -> None:
        """A node sphere was clicked in this client."""
        if self.link_mode.value and self.selected and node_id != self.selected:
            op = Disconnect if self.owner.graph.has_edge(self.selected, node_id) else Connect
            self._run(op(self.selected, node_id))
            return
        self.select(node_id)

    def select(self, node_id: str | None) -> None:
        self.selected = node_id
        if self._gizmo is not None:
            self._gizmo.remove()
            self._gizmo = None
        if node_id is None:
            self.selected_text.value = ""
            return
        node = self.owner.editor.scenario.node(node_id)
        self.selected_text.value = node_id
        self.kind.value = node.kind
        self._gizmo = self.client.scene.add_transform_controls(
            "/editor/gizmo",
            scale=self.owner.config.gizmo_scale,
            disable_rotations=True,
            depth_test=False,
            position=tuple(float(v) for v in node.position),
        )
        gizmo = self._gizmo

        @gizmo.on_drag_end
        def _(_: viser.TransformControlsEvent) -> None:
            if self.selected is None:
                return
            moved = self._run(MoveNode(self.selected, tuple(float(v) for v in gizmo.position)))  # type: ignore[arg-type]
            if moved is None:
                gizmo.position = tuple(float(v) for v in self.owner.editor.scenario.node(self.selected).position)

        self.say(f"Selected {node_id} ({node.kind}). Drag the gizmo to move it.")

    def _scene_click(self, event: viser.SceneClickEvent) -> None:
        if not self.add_mode.value:
            return
        origin = np.asarray(event.ray_origin, dtype=np.float64)
        direction = np.asarray(event.ray_direction, dtype=np.float64)
        if _ray_passes_node(origin, direction, self.owner.graph_view.positions, self.owner.config.node_radius * 1.6):
            return
        scenario = self.owner.editor.scenario
        hit = pick_floor(origin, direction, self.owner.graph.boxes, ground_z=scenario.arena.min[2])
        if hit is None:
            self.say("the click did not meet the floor", error=True)
            return
        if not hit.on_floor:
            self.say(f"the click hit {hit.box_id}, not the floor or a platform", error=True)
            return
        pos = (hit.point[0], hit.point[1], hit.floor_z + self.owner.config.node_height)
        result = self._run(AddNode(pos, self.new_kind.value))  # type: ignore[arg-type]
        if result is not None and result.node_id is not None:
            self.select(result.node_id)

    def _with_selected(self, make: Callable[[str], GraphEdit]) -> None:
        if self.selected is None:
            self.say("select a node first", error=True)
            return
        self._run(make(self.selected))

    def _edge(self, op: type[Connect] | type[Disconnect]) -> None:
        other = self.other.value.strip()
        if self.selected is None or not other:
            self.say("select a node and type the id of the other end", error=True)
            return
        self._run(op(self.selected, other))

    def _undo(self) -> None:
        try:
            self.owner.undo()
        except EditRefused as exc:
            self.say(exc.reason, error=True)
            return
        self.say("undone")

    def _save(self, name: str | None) -> None:
        try:
            path = self.owner.save(name or None)
        except EditRefused as exc:
            self.say(exc.reason, error=True)
            return
        self.say(f"saved to {path.name}")

    def graph_changed(self) -> None:
        """Keep the selection and gizmo in step after any client's edit."""
        ids = {n.id for n in self.owner.editor.scenario.graph.nodes}
        if self.selected is not None and self.selected not in ids:
            self.select(None)
        elif self.selected is not None and self._gizmo is not None:
            self._gizmo.position = tuple(float(v) for v in self.owner.editor.scenario.node(self.selected).position)


class InspectPanel:
    """Post-flight map inspection for one client: the first folder of the panel, open by default.

    Opening a map hides the live clouds (the "Live clouds" box brings them back; the live
    clouds are one set shared by every client, so this is the scene's switch, not this
    tab's) and frames the camera on the map. Each UAV's cloud, the merged map and the
    trajectories switch on and off; colour by height, by UAV or by normal; point size;
    "Measure" turns clicks into picked map points, and two picks give their distance (a
    line and a label in the scene, the figure in metres in the panel); downloads send the
    stored PLY or PCD, merged or of one UAV.
    """

    def __init__(self, client: viser.ClientHandle, owner: SceneOwner) -> None:
        self.client = client
        self.owner = owner
        self.view = MapView(client.scene, point_size=owner.config.map_point_size)
        self._layer_boxes: list[viser.GuiCheckboxHandle] = []
        self.picks: list[np.ndarray] = []
        self.distance_m: float | None = None
        self._measure_nodes: list[Any] = []
        gui = client.gui
        with gui.add_folder("Inspect map", order=1, expand_by_default=True) as self.folder:
            self.mission = gui.add_dropdown("Completed mission", ("(none)",), initial_value="(none)")
            self.refresh_btn = gui.add_button("Refresh list")
            self.open_btn = gui.add_button("Open map")
            self.live = gui.add_checkbox("Live clouds", initial_value=True, hint="Every UAV's live LiDAR cloud")
            self.point_size = gui.add_slider(
                "Point size (m)", min=0.005, max=0.15, step=0.005, initial_value=owner.config.map_point_size
            )
            self.color_mode = gui.add_dropdown("Colour by", ("height", "uav", "normal"), initial_value="height")
            self.trajectories = gui.add_checkbox("Trajectories", initial_value=True)
            self.measure = gui.add_checkbox("Measure", initial_value=False, hint="Click two map points")
            self.measured = gui.add_markdown("")
            self.file = gui.add_dropdown("File", ("merged",), initial_value="merged")
            self.download_btn = gui.add_button("Download PLY")
            self.download_pcd_btn = gui.add_button("Download PCD")
            self.layers_folder = gui.add_folder("Layers")
            self.info = gui.add_markdown("")
        self.refresh_btn.on_click(lambda _: self.refresh())
        self.open_btn.on_click(lambda _: self.open(self.mission.value))
        self.live.on_update(lambda _: self.owner.set_live_clouds_visible(self.live.value))
        self.point_size.on_update(lambda _: self.view.set_point_size(self.point_size.value))
        self.color_mode.on_update(lambda _: self.view.set_color_mode(self.color_mode.value))  # type: ignore[arg-type]
        self.trajectories.on_update(lambda _: self.view.set_trajectories_visible(self.trajectories.value))
        self.measure.on_update(lambda _: self._reset_measure())
        self.download_btn.on_click(lambda _: self._download("ply"))
        self.download_pcd_btn.on_click(lambda _: self._download("pcd"))
        client.scene.on_click()(self._scene_click)
        self.refresh()

    def refresh(self) -> None:
        ids = self.owner.completed_missions()
        options = tuple(ids) if ids else ("(none)",)
        self.mission.options = options
        if self.mission.value not in options:
            self.mission.value = options[-1]

    def open(self, mission_id: str) -> bool:
        """Load a completed mission's map into this client's scene, hide the live clouds, frame it."""
        if mission_id == "(none)":
            self.info.content = "No completed mission yet."
            return False
        try:
            mission_map = self.owner.load_map(mission_id)
        except (KeyError, LookupError, ValueError, OSError) as exc:
            self.info.content = f"Cannot open {html.escape(mission_id)}: {html.escape(str(exc))}"
            return False
        self._reset_measure()
        self.view.load(mission_map)
        self.view.set_color_mode(self.color_mode.value)  # type: ignore[arg-type]
        self.live.value = False
        self.owner.set_live_clouds_visible(False)
        self._frame()
        for box in self._layer_boxes:
            box.remove()
        self._layer_boxes.clear()
        with self.layers_folder:
            for layer in self.view.layers:
                box = self.client.gui.add_checkbox(
                    "merged map" if layer == "merged" else layer.replace("uav:", "cloud "),
                    initial_value=layer in self.view.visible_layers(),
                )
                box.on_update(lambda _, layer=layer, box=box: self.view.set_visible(layer, box.value))
                self._layer_boxes.append(box)
        self.file.options = ("merged", *mission_map.per_uav)
        self.file.value = "merged"
        n = len(mission_map.merged)
        where = "stored merged map" if mission_map.source == "stored" else "live scan clouds (not merged)"
        text = f"{n:,} points, {len(mission_map.per_uav)} UAV clouds, {len(mission_map.trajectories)} trajectories"
        self.info.content = f"Map of **{html.escape(mission_id)}** open ({where}): {text}."
        self.client.add_notification(f"Map of {mission_id} open", text, color="blue", auto_close_seconds=20.0)
        return True

    def _frame(self) -> None:
        """Point this client's camera at the map from the south, above, far enough to see all of it."""
        box = self.view.bounds()
        if box is None:
            return
        position, look_at = frame_camera(*box)
        cam = self.client.camera
        cam.position = position  # moves look_at along with it (viser), so look_at goes second
        cam.look_at = look_at

    # -- measuring -------------------------------------------------------------------
    def _reset_measure(self) -> None:
        self.picks.clear()
        self.distance_m = None
        for node in self._measure_nodes:
            node.remove()
        self._measure_nodes.clear()
        if not self.measure.value:
            self.measured.content = ""
            return
        cam = self.client.camera
        pos, at = (", ".join(f"{float(v):.3f}" for v in x) for x in (cam.position, cam.look_at))
        fov = float(np.degrees(cam.fov))
        self.measured.content = f"Click two map points. (camera ({pos}) m looking at ({at}) m, fov {fov:.2f}°)"

    def _scene_click(self, event: viser.SceneClickEvent) -> None:
        if not self.measure.value or self.view.mission is None:
            return
        hit = self.view.pick(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        if hit is None:
            self.measured.content = "No map point under the click; click on the cloud."
            return
        self.add_pick(hit)

    def add_pick(self, point: np.ndarray) -> float | None:
        """Add a picked point; the second one gives the distance (a third starts again)."""
        if len(self.picks) == 2:
            self._reset_measure()
        self.picks.append(np.asarray(point, dtype=np.float64))
        k = len(self.picks)
        self._measure_nodes.append(
            self.client.scene.add_icosphere(
                f"/inspect/measure/p{k}", radius=0.05, color=(233, 30, 99), position=tuple(float(v) for v in point)
            )
        )
        if k == 1:
            p = self.picks[0]
            self.measured.content = f"Point 1: ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m. Click a second point."
            return None
        a, b = self.picks
        self.distance_m = float(np.linalg.norm(b - a))
        seg = np.array([[a, b]], dtype=np.float32)
        self._measure_nodes.append(
            self.client.scene.add_line_segments("/inspect/measure/line", seg, colors=(233, 30, 99), thickness=0.02)
        )
        self._measure_nodes.append(
            self.client.scene.add_label(
                "/inspect/measure/label", f"{self.distance_m:.2f} m", position=tuple((a + b) / 2)
            )
        )
        self.measured.content = f"Distance: **{self.distance_m:.2f} m**"
        return self.distance_m

    # -- downloads -------------------------------------------------------------------
    def _download(self, ext: str) -> None:
        m = self.view.mission
        if m is None:
            self.info.content = "Open a map first."
            return
        name = self.file.value
        stored = self.owner.stored_file(m.mission_id, f"{name}.{ext}")
        if stored is not None:
            self.client.send_file_download(f"{m.mission_id}_{name}.{ext}", stored.read_bytes())
            return
        if ext != "ply":
            self.info.content = f"No stored {ext.upper()} for {html.escape(m.mission_id)}: the map is not merged yet."
            return
        pts = np.asarray(m.merged if name == "merged" else m.per_uav[name], dtype=np.float32)
        from web.scene.colors import height_colors

        self.client.send_file_download(f"{m.mission_id}_{name}.ply", ply_bytes(pts, height_colors(pts[:, 2])))

    def describe(self) -> dict[str, Any]:
        return {
            "mission": self.view.mission.mission_id if self.view.mission else None,
            "layers": self.view.layers,
            "visible": self.view.visible_layers(),
            "live_clouds": self.live.value,
            "distance_m": self.distance_m,
        }
