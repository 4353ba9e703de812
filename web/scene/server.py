"""The 3-D scene server: one loopback viser instance showing the arena, graph, UAVs, clouds.

:class:`SceneServer` owns the viser server (bound to 127.0.0.1 on an OS-chosen port that
callers read back from :attr:`SceneServer.port`), the shared views and the graph editor.
The mission server feeds it (``update_uav``, ``set_path``, ``set_node_states``,
``add_scan``); browsers reach it only through the token-checked proxy in
:mod:`web.scene.proxy`.

Loopback is not a boundary (any local process can reach viser's port), so every viser
connection must present a ticket: a single-use secret the proxy obtains from
:meth:`SceneServer.admit` and sends in the ``X-Coopsar-Ticket`` handshake header. The ticket
carries the connection's role; a connection without a valid one is closed (code 4401)
before viser sends it anything, so it gets neither a role nor the scene. Roles are bound to
the connection that presented the ticket, never handed to "whoever connects next".
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from numpy.typing import NDArray

from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from web.scene.arena_view import ArenaView
from web.scene.clouds import LiveClouds
from web.scene.colors import uav_color
from web.scene.config import SceneConfig
from web.scene.editor import EditGuard, GraphEditor
from web.scene.edits import EditRefused, EditResult, GraphEdit
from web.scene.graph_view import GraphView
from web.scene.map_view import MissionMap
from web.scene.panels import EditorPanel, InspectPanel
from web.scene.replay_view import ReplayPanel
from web.scene.uav_view import UavView

if TYPE_CHECKING:
    from web.scene.replay import MissionReplay

log = logging.getLogger(__name__)

Role = str
MapLister = Callable[[], list[str]]
MapLoader = Callable[[str], MissionMap]
ReplayLoader = Callable[[str], "MissionReplay"]
EditNotice = Callable[[EditResult | None, str], None]
CallInApp = Callable[[Callable[[], Any]], Any]
"""Runs a function where the app's state lives (its event loop) and returns the result."""


@dataclass
class ClientInfo:
    """What the scene knows about one connected browser tab."""

    role: Role
    view_id: str | None
    editor: EditorPanel | None = None
    inspect: InspectPanel | None = None
    replay: ReplayPanel | None = None
    connected_at: float = field(default_factory=time.time)


TICKET_HEADER = "x-coopsar-ticket"
"""Handshake header in which the proxy passes a connection's ticket to viser."""
TICKET_TTL_S = 15.0
REFUSED_CODE = 4401


@dataclass(frozen=True)
class _Ticket:
    role: Role
    view_id: str
    expires: float


class _Admissions:
    """Tickets issued to the proxy and the viser connections they admitted (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tickets: dict[str, _Ticket] = {}
        self._admitted: dict[int, tuple[Role, str]] = {}
        self.refused = 0

    def issue(self, role: Role, view_id: str, ttl: float) -> str:
        ticket = secrets.token_urlsafe(32)
        now = time.monotonic()
        with self._lock:
            self._tickets = {k: t for k, t in self._tickets.items() if t.expires > now}
            self._tickets[ticket] = _Ticket(role, view_id, now + ttl)
        return ticket

    def redeem(self, client_id: int, ticket: str | None) -> tuple[Role, str] | None:
        """Bind a connection to its ticket's role (single use); None when invalid or spent."""
        with self._lock:
            found = self._tickets.pop(ticket, None) if ticket else None
            if found is None or found.expires <= time.monotonic():
                self.refused += 1
                return None
            self._admitted[client_id] = (found.role, found.view_id)
            return found.role, found.view_id

    def of(self, client_id: int) -> tuple[Role, str] | None:
        with self._lock:
            return self._admitted.get(client_id)

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._admitted.pop(client_id, None)


INITIAL_FOV_DEG = 75.0
"""Vertical field of view of viser's default camera (three.js's default)."""


def initial_camera(scenario: Scenario) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Camera position and look-at point of a new client: the arena from the south, above."""
    lo, hi = np.array(scenario.arena.min), np.array(scenario.arena.max)
    centre = (lo + hi) / 2.0
    span = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    look_at = (float(centre[0]), float(centre[1]), float(lo[2]))
    return (float(centre[0]), float(centre[1]) - 0.5 * span, float(lo[2]) + 0.75 * span), look_at


class SceneServer:
    """The viser scene of one scenario, its editor and its per-client panels.

    Args:
        scenario: the scenario shown and edited.
        path: the scenario's file, where "Save" writes.
        config: scene settings.
        guard: veto for edits while a mission runs (see :data:`web.scene.editor.EditGuard`).
    """

    def __init__(
        self,
        scenario: Scenario,
        path: Path | None = None,
        config: SceneConfig | None = None,
        guard: EditGuard | None = None,
        editor: GraphEditor | None = None,
        call_in_app: CallInApp | None = None,
    ) -> None:
        self.config = config or SceneConfig()
        self.editor = editor or GraphEditor(scenario, path, guard)
        self.graph = WaypointGraph(self.editor.scenario)
        self._call: CallInApp = call_in_app or (lambda fn: fn())
        self.clients: dict[int, ClientInfo] = {}
        self.list_maps: MapLister = list
        self.save_fn: Callable[[str | None], Path] = self.editor.save
        self.load_map_fn: MapLoader | None = None
        self.stored_file_fn: Callable[[str, str], Path | None] | None = None
        """(mission, file name) -> a stored map file (``merged.pcd``, ``uav1.ply``...) or None."""
        self.list_replays: MapLister = list
        """Missions of the history that can be replayed (ended ones), oldest first."""
        self.load_replay_fn: ReplayLoader | None = None
        self.live_clouds_visible = True
        self._replaying: set[int] = set()
        self._edit_notices: list[EditNotice] = []
        self._admissions = _Admissions()
        self._lock = threading.RLock()
        self._viser: viser.ViserServer | None = None
        self.editor.on_edit(self._after_edit)
        self.editor.on_replace(self._after_replace)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> SceneServer:
        """Start viser on loopback and draw the scenario."""
        server = viser.ViserServer(host=self.config.host, port=self.config.port, label="coopsar", verbose=False)
        self._viser = server
        server.gui.configure_theme(show_logo=False, show_share_button=False, control_width="medium")
        # Docked, the panel takes its own column beside the canvas instead of floating over
        # the right third of the 3-D view; the user can still minimise it.
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("+z")
        position, look_at = initial_camera(self.editor.scenario)
        server.initial_camera.look_at = look_at
        server.initial_camera.position = position
        self.arena_view = ArenaView(server.scene, self.config)
        self.graph_view = GraphView(server.scene, self.config, on_click=self._node_clicked)
        self.uav_view = UavView(server.scene, self.config)
        self.clouds = LiveClouds(server.scene, self.config)
        self._draw_all()
        # Checked on the raw connection, before viser starts sending it the scene. The hook
        # reads viser's private connection table: refuse to serve if it is not there.
        if not hasattr(server._websock_server, "_live_connections"):
            server.stop()
            raise RuntimeError(f"viser {viser.__version__} hides its connections: scene tickets cannot be checked")
        server._websock_server.on_client_connect(self._check_ticket)
        server.on_client_connect(self._client_connected)
        server.on_client_disconnect(self._client_disconnected)
        return self

    def stop(self) -> None:
        if self._viser is not None:
            self._viser.stop()
            self._viser = None

    @property
    def viser(self) -> viser.ViserServer:
        if self._viser is None:
            raise RuntimeError("scene server not started")
        return self._viser

    @property
    def host(self) -> str:
        return self.viser.get_host()

    @property
    def port(self) -> int:
        """The port viser actually bound (never assume the requested one)."""
        return self.viser.get_port()

    def _draw_all(self) -> None:
        scenario = self.editor.scenario
        self.arena_view.draw(scenario)
        self.graph_view.draw(scenario, self.graph)
        self.uav_view.draw(scenario)
        for i, uav in enumerate(scenario.uavs):
            self.clouds.add_uav(uav.id, uav_color(i))

    # -- roles and clients -----------------------------------------------------------
    def admit(self, role: Role, view_id: str, ttl: float = TICKET_TTL_S) -> str:
        """A single-use ticket for one viser connection with ``role`` (the proxy's call).

        Send it as the :data:`TICKET_HEADER` of the websocket handshake; it expires after
        ``ttl`` seconds.
        """
        return self._admissions.issue(role, view_id, ttl)

    @property
    def refused_connections(self) -> int:
        """How many viser connections were closed for lacking a valid ticket."""
        return self._admissions.refused

    def _raw_connection(self, client_id: int) -> Any:
        return getattr(self.viser._websock_server, "_live_connections", {}).get(client_id)

    async def _check_ticket(self, conn: Any) -> None:
        """viser's low-level connect hook: admit the connection or close it unseen."""
        raw = self._raw_connection(conn.client_id)
        request = getattr(raw, "request", None)
        ticket = request.headers.get(TICKET_HEADER) if request is not None else None
        if self._admissions.redeem(conn.client_id, ticket) is not None:
            return
        log.warning("refused a scene connection without a valid ticket (client %s)", conn.client_id)
        if raw is not None:
            await raw.close(REFUSED_CODE, "not admitted: open the scene from the dashboard")

    def _close_unadmitted(self, client_id: int) -> None:
        raw = self._raw_connection(client_id)
        loop = getattr(self.viser._websock_server, "_background_event_loop", None)
        if raw is not None and loop is not None:
            asyncio.run_coroutine_threadsafe(raw.close(REFUSED_CODE, "not admitted"), loop)

    def _client_connected(self, client: viser.ClientHandle) -> None:
        admitted = self._admissions.of(client.client_id)
        if admitted is None:  # e.g. connected before the ticket hook was installed
            log.warning("scene client %s has no ticket; closing it", client.client_id)
            self._close_unadmitted(client.client_id)
            return
        role, view_id = admitted
        info = ClientInfo(role=role, view_id=view_id)
        with self._lock:
            self.clients[client.client_id] = info
        try:
            client.gui.add_markdown(f"Signed in as **{role}**", order=0)
            if role == "operator":
                info.editor = EditorPanel(client, self)
            info.inspect = InspectPanel(client, self)
            info.replay = ReplayPanel(client, self)
        except Exception:
            log.exception("building panels for client %s failed", client.client_id)

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        self._admissions.forget(client.client_id)
        with self._lock:
            info = self.clients.pop(client.client_id, None)
        if info is not None and info.replay is not None:
            info.replay.stop()
        self.replay_ended(client.client_id)

    def role_of(self, client_id: int) -> Role | None:
        """The role of a connected client; None for a connection that was never admitted."""
        with self._lock:
            info = self.clients.get(client_id)
            return info.role if info is not None else None

    def client_for_view(self, view_id: str) -> tuple[viser.ClientHandle, ClientInfo] | None:
        """The connected client opened with ``view_id`` (from the dashboard's iframe)."""
        with self._lock:
            match = [cid for cid, info in self.clients.items() if info.view_id == view_id]
        if not match:
            return None
        client = self.viser.get_clients().get(match[-1])
        return (client, self.clients[match[-1]]) if client is not None else None

    def _node_clicked(self, node_id: str, client: viser.ClientHandle) -> None:
        with self._lock:
            info = self.clients.get(client.client_id)
        if info is not None and info.role == "operator" and info.editor is not None:
            info.editor.node_clicked(node_id)

    # -- editing ---------------------------------------------------------------------
    def on_edit_notice(self, notice: EditNotice) -> None:
        """Call ``notice(result, source)`` after each accepted edit (``result`` None for undo)."""
        self._edit_notices.append(notice)

    def apply_edit(self, edit: GraphEdit, source: str = "scene") -> EditResult:
        """Apply an edit through the shared editor (validated like a loaded file).

        Raises:
            EditRefused: with the reason.
        """
        result = self._call(lambda: self.editor.apply(edit))
        for notice in list(self._edit_notices):
            try:
                notice(result, source)
            except Exception:
                log.exception("edit notice failed")
        return result

    def undo(self) -> None:
        self._call(self.editor.undo)
        for notice in list(self._edit_notices):
            try:
                notice(None, "undo")
            except Exception:
                log.exception("edit notice failed")

    def save(self, name: str | None = None) -> Path:
        return self._call(lambda: self.save_fn(name))

    def _after_replace(self, scenario: Scenario) -> None:
        """Another scenario file was loaded: redraw everything."""
        with self._lock:
            self.graph = WaypointGraph(scenario)
            if self._viser is None:
                return
            with self.viser.atomic():
                self.clouds.clear()
                self._draw_all()
            panels = [info.editor for info in self.clients.values() if info.editor is not None]
        for panel in panels:
            panel.select(None)

    def _after_edit(self, _: EditResult | None) -> None:
        scenario = self.editor.scenario
        with self._lock:
            self.graph = WaypointGraph(scenario)
            if self._viser is not None:
                with self.viser.atomic():
                    self.graph_view.draw(scenario, self.graph)
            panels = [info.editor for info in self.clients.values() if info.editor is not None]
        for panel in panels:
            try:
                panel.graph_changed()
            except Exception:
                log.exception("editor panel refresh failed")

    # -- live feed -------------------------------------------------------------------
    def update_uav(self, uav_id: str, position: tuple[float, float, float], yaw: float = 0.0) -> None:
        """Move a UAV (telemetry)."""
        self.uav_view.update_pose(uav_id, position, yaw)

    def set_path(self, uav_id: str, node_ids: list[str]) -> None:
        """Show a UAV's planned node path (unknown node ids are skipped)."""
        pos = self.graph_view.positions
        self.uav_view.set_path(uav_id, [pos[n] for n in node_ids if n in pos])

    def set_node_states(self, states: dict[str, str]) -> None:
        """Colour nodes by state: ``free``, ``assigned`` or ``visited``."""
        self.graph_view.set_states(states)

    def add_scan(self, uav_id: str, points: NDArray[np.floating]) -> int:
        """Add one LiDAR scan (world-frame points) to a UAV's live cloud."""
        return self.clouds.add_scan(uav_id, points)

    def clear_scans(self) -> None:
        """Remove every UAV's live cloud (a new mission's live clouds start empty)."""
        self.clouds.clear()

    # -- maps ------------------------------------------------------------------------
    def completed_missions(self) -> list[str]:
        try:
            return list(self.list_maps())
        except Exception:
            log.exception("listing completed missions failed")
            return []

    def set_live_clouds_visible(self, visible: bool) -> None:
        """Show or hide every UAV's live cloud (one shared set: this is the scene's switch).

        While any client replays a past mission the live clouds stay hidden; the switch's
        setting applies again once the last replay is closed.
        """
        self.live_clouds_visible = bool(visible)
        self._apply_live_clouds()

    def _apply_live_clouds(self) -> None:
        with self._lock:
            shown = self.live_clouds_visible and not self._replaying
        for uav in self.editor.scenario.uavs:
            self.clouds.set_visible(uav.id, shown)

    @property
    def live_clouds_shown(self) -> bool:
        """Whether the live clouds are drawn now (the switch on and no replay open)."""
        with self._lock:
            return self.live_clouds_visible and not self._replaying

    # -- replays ---------------------------------------------------------------------
    def replayable_missions(self) -> list[str]:
        try:
            return list(self.list_replays())
        except Exception:
            log.exception("listing replayable missions failed")
            return []

    def load_replay(self, mission_id: str) -> MissionReplay:
        """A past mission's timeline (:class:`web.scene.replay.MissionReplay`).

        Raises:
            LookupError: no history is attached, or it has no such mission.
            ValueError: the mission's stored scenario does not parse.
        """
        if self.load_replay_fn is None:
            raise LookupError("no mission history is attached")
        return self.load_replay_fn(mission_id)

    def replay_started(self, client_id: int) -> None:
        """A client opened a replay: the live clouds hide until every replay is closed."""
        with self._lock:
            self._replaying.add(client_id)
        self._apply_live_clouds()

    def replay_ended(self, client_id: int) -> None:
        with self._lock:
            if client_id not in self._replaying:
                return
            self._replaying.discard(client_id)
        self._apply_live_clouds()

    def replay_panel_for_view(self, view_id: str) -> ReplayPanel | None:
        """The replay timeline of the browser tab that owns ``view_id`` (None: not connected)."""
        found = self.client_for_view(view_id)
        return None if found is None else found[1].replay

    def stored_file(self, mission_id: str, name: str) -> Path | None:
        """A file of a mission's stored merged map, or None (no store attached, not merged)."""
        return self.stored_file_fn(mission_id, name) if self.stored_file_fn is not None else None

    def load_map(self, mission_id: str) -> MissionMap:
        if self.load_map_fn is None:
            raise LookupError("no map store is attached")
        return self.load_map_fn(mission_id)

    def open_map_for_view(self, view_id: str, mission_id: str) -> bool:
        """Open a completed mission's map in the browser tab that owns ``view_id``."""
        found = self.client_for_view(view_id)
        if found is None or found[1].inspect is None:
            return False
        panel = found[1].inspect
        panel.refresh()
        if mission_id in panel.mission.options:
            panel.mission.value = mission_id
        return panel.open(mission_id)


__all__ = ["ClientInfo", "EditRefused", "SceneServer"]
