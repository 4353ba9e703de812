"""A past mission replayed in one client's scene, and the timeline that drives it.

:class:`ReplayView` draws a :class:`web.scene.replay.ReplayFrame` into a client's own scene
(under ``/replay/``, so each browser tab replays on its own and the live scene is left as it
is): a marker per UAV at its pose, its flown trail and its planned path, the nodes assigned or
visited, and the cloud grown so far. Moving along the timeline only sends what changed: the
cloud is cut into blocks of :data:`BLOCK_SCANS` scans, each sent once and then only shown or
hidden, plus one small tail block for the scans past the last whole block, so scrubbing back
and forth never re-sends the whole cloud.

:class:`ReplayPanel` is the timeline in the panel: a mission of the history, Open, Play/Pause,
a time slider in seconds, a speed, Close. While a replay is open the live clouds are hidden
(:meth:`web.scene.server.SceneServer.replay_started`); closing it brings them back.
"""

from __future__ import annotations

import html
import logging
import threading
import time
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser
from numpy.typing import NDArray

from web.scene.colors import NODE_STATE, uav_color
from web.scene.map_view import frame_camera
from web.scene.uav_view import yaw_wxyz

if TYPE_CHECKING:
    from web.scene.config import SceneConfig
    from web.scene.replay import MissionReplay, ReplayFrame

log = logging.getLogger(__name__)

BLOCK_SCANS = 25
"""Scans per cloud block (a block is sent once, then only shown or hidden)."""
MAX_TRAIL_POINTS = 2000
SPEEDS = ("0.5x", "1x", "2x", "5x", "10x", "20x")
PLAY_PERIOD_S = 0.1
NONE = "(none)"


def _polyline(points: NDArray[np.floating]) -> NDArray[np.float32]:
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return np.stack([p[:-1], p[1:]], axis=1)


class ReplayView:
    """One replay drawn in a client's scene (see the module docstring).

    Args:
        scene: the client's scene (``client.scene``).
        config: scene settings (node radius).
        point_size: cloud point size, metres.
        block_scans: scans per cloud block.
    """

    def __init__(
        self, scene: viser.SceneApi, config: SceneConfig, point_size: float = 0.03, block_scans: int = BLOCK_SCANS
    ) -> None:
        if block_scans < 1:
            raise ValueError(f"block_scans must be at least 1, got {block_scans}")
        self._scene = scene
        self._config = config
        self.point_size = point_size
        self.block_scans = block_scans
        self.replay: MissionReplay | None = None
        self.frame: ReplayFrame | None = None
        self._markers: dict[str, viser.FrameHandle] = {}
        self._blocks: dict[str, dict[int, viser.PointCloudHandle]] = {}
        self._tails: dict[str, tuple[int, viser.PointCloudHandle | None]] = {}
        self._trails: dict[str, tuple[int, viser.LineSegmentsHandle | None]] = {}
        self._paths: dict[str, tuple[tuple[str, ...], viser.LineSegmentsHandle | None]] = {}
        self._nodes: dict[str, tuple[str, viser.IcosphereHandle]] = {}
        self.points_shown = 0

    def load(self, replay: MissionReplay) -> None:
        """Start showing ``replay`` (replacing any shown before), at time 0."""
        self.clear()
        self.replay = replay
        for i, uav_id in enumerate(replay.uav_ids):
            home = replay.tracks[uav_id].home
            radius = replay.scenario.uav(uav_id).radius if uav_id in {u.id for u in replay.scenario.uavs} else 0.3
            frame = self._scene.add_frame(
                f"/replay/uavs/{uav_id}", axes_length=0.45, axes_radius=0.02, position=home[:3], wxyz=yaw_wxyz(home[3])
            )
            # the body and label are children of the frame: they go when it is removed
            self._scene.add_icosphere(f"/replay/uavs/{uav_id}/body", radius=radius * 0.45, color=uav_color(i))
            self._scene.add_label(
                f"/replay/uavs/{uav_id}/label", f"{uav_id} (replay)", position=(0.0, 0.0, 0.35), anchor="bottom-center"
            )
            self._markers[uav_id] = frame
        self.show(0.0)

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The box the whole flight covers: every scan pose and the final cloud (for the camera)."""
        if self.replay is None:
            return None
        parts = [tr.points for tr in self.replay.tracks.values() if len(tr.points)]
        parts += [tr.poses[:, :3] for tr in self.replay.tracks.values() if len(tr.poses)]
        if not parts:
            return None
        pts = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])
        return np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)

    def show(self, t: float) -> ReplayFrame:
        """Bring the scene to the state at ``t`` (seconds on the replay's timeline)."""
        if self.replay is None:
            raise LookupError("no replay is open")
        frame = self.replay.at(t)
        for i, uav_id in enumerate(self.replay.uav_ids):
            x, y, z, yaw = frame.poses[uav_id]
            marker = self._markers[uav_id]
            marker.position = (x, y, z)
            marker.wxyz = yaw_wxyz(yaw)
            self._show_cloud(uav_id, frame.scans[uav_id], uav_color(i))
            self._show_trail(uav_id, frame.scans[uav_id], uav_color(i))
            self._show_path(uav_id, (x, y, z), tuple(frame.paths.get(uav_id, ())), uav_color(i))
        self._show_nodes(frame.states)
        self.points_shown = self._count_shown()
        self.frame = frame
        return frame

    # -- the parts ---------------------------------------------------------------------
    def _show_cloud(self, uav_id: str, n: int, color: tuple[int, int, int]) -> None:
        assert self.replay is not None
        track = self.replay.tracks[uav_id]
        blocks = self._blocks.setdefault(uav_id, {})
        size = self.block_scans
        whole = n // size
        for k in range(whole):
            if k not in blocks:
                pts = track.points[track.offsets[k * size] : track.offsets[(k + 1) * size]]
                blocks[k] = self._cloud(f"/replay/cloud/{uav_id}/b{k:05d}", pts, color)
        for k, h in blocks.items():
            h.visible = k < whole
        tail_from = whole * size
        shown, handle = self._tails.get(uav_id, (-1, None))
        if shown != n:
            if handle is not None:
                handle.remove()
            pts = track.points[track.offsets[tail_from] : track.offsets[n]]
            handle = self._cloud(f"/replay/cloud/{uav_id}/tail", pts, color) if len(pts) else None
            self._tails[uav_id] = (n, handle)

    def _count_shown(self) -> int:
        """Points drawn now: the visible blocks and the tails (what the browser shows)."""
        blocks = sum(len(h.points) for b in self._blocks.values() for h in b.values() if h.visible)
        return blocks + sum(len(h.points) for _, h in self._tails.values() if h is not None)

    def _cloud(self, name: str, pts: NDArray[np.float32], color: tuple[int, int, int]) -> viser.PointCloudHandle:
        centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
        return self._scene.add_point_cloud(
            name,
            points=(pts - centre).astype(np.float32),
            colors=color,
            point_size=self.point_size,
            precision="float16",
            position=(float(centre[0]), float(centre[1]), float(centre[2])),
        )

    def _show_trail(self, uav_id: str, n: int, color: tuple[int, int, int]) -> None:
        assert self.replay is not None
        shown, handle = self._trails.get(uav_id, (-1, None))
        if shown == n:
            return
        if handle is not None:
            handle.remove()
            handle = None
        pts = self.replay.tracks[uav_id].poses[:n, :3]
        pts = pts[:: max(1, len(pts) // MAX_TRAIL_POINTS)]
        if len(pts) >= 2:
            handle = self._scene.add_line_segments(
                f"/replay/trails/{uav_id}", _polyline(pts), colors=color, thickness=0.025
            )
        self._trails[uav_id] = (n, handle)

    def _show_path(
        self, uav_id: str, at: tuple[float, float, float], nodes: tuple[str, ...], color: tuple[int, int, int]
    ) -> None:
        assert self.replay is not None
        shown, handle = self._paths.get(uav_id, ((), None))
        if handle is not None:
            if shown == nodes:
                return
            handle.remove()
            handle = None
        if nodes:
            pts = np.array([at, *(self.replay.node_position(n) for n in nodes)])
            light = tuple(int(c + (255 - c) * 0.45) for c in color)
            handle = self._scene.add_line_segments(
                f"/replay/paths/{uav_id}", _polyline(pts), colors=light, thickness=0.045
            )
        self._paths[uav_id] = (nodes, handle)

    def _show_nodes(self, states: dict[str, str]) -> None:
        assert self.replay is not None
        for node_id in list(self._nodes):
            state, handle = self._nodes[node_id]
            if states.get(node_id) != state:
                handle.remove()
                del self._nodes[node_id]
        for node_id, state in states.items():
            if node_id in self._nodes or node_id not in self.replay.graph.index:
                continue
            handle = self._scene.add_icosphere(
                f"/replay/nodes/{node_id}",
                radius=self._config.node_radius * 1.35,
                color=NODE_STATE.get(state, NODE_STATE["free"]),
                opacity=0.6,
                position=self.replay.node_position(node_id),
            )
            self._nodes[node_id] = (state, handle)

    def clear(self) -> None:
        """Remove everything this replay drew."""
        handles: list[Any] = list(self._markers.values())
        handles += [h for blocks in self._blocks.values() for h in blocks.values()]
        handles += [h for _, h in (*self._tails.values(), *self._trails.values(), *self._paths.values())]
        handles += [h for _, h in self._nodes.values()]
        for h in handles:
            if h is not None:
                h.remove()
        for table in (self._markers, self._blocks, self._tails, self._trails, self._paths, self._nodes):
            table.clear()
        self.replay = None
        self.frame = None
        self.points_shown = 0

    def describe(self) -> dict[str, Any]:
        """What the scene shows now: the mission, time, points drawn and each marker's position."""
        if self.replay is None or self.frame is None:
            return {"mission_id": None}
        return {
            "mission_id": self.replay.mission_id,
            "t": self.frame.t,
            "duration": self.replay.duration,
            "points": self.points_shown,
            "total_points": int(sum(int(tr.offsets[-1]) for tr in self.replay.tracks.values())),
            "scans": dict(self.frame.scans),
            "markers": {u: [float(v) for v in h.position] for u, h in self._markers.items()},
            "yaw": {u: float(self.frame.poses[u][3]) for u in self._markers},
            "paths": {u: list(p) for u, p in self.frame.paths.items()},
            "nodes": {n: s for n, (s, _) in self._nodes.items()},
            "done": self.frame.done,
            "tasks": self.replay.tasks,
        }


class ReplayOwner(Protocol):
    """What the replay panel needs of the scene server (:class:`web.scene.server.SceneServer`)."""

    config: SceneConfig
    live_clouds_visible: bool

    @property
    def live_clouds_shown(self) -> bool: ...

    def replayable_missions(self) -> list[str]: ...

    def load_replay(self, mission_id: str) -> MissionReplay: ...

    def replay_started(self, client_id: int) -> None: ...

    def replay_ended(self, client_id: int) -> None: ...


class ReplayPanel:
    """The timeline of one client: pick a past mission, open it, play, pause, scrub, close.

    The slider is the one place the time is set: Play advances it (``speed`` times real
    time, every :data:`PLAY_PERIOD_S`), a drag or a typed value moves it, and every change of
    it redraws the scene at that time.
    """

    def __init__(self, client: viser.ClientHandle, owner: ReplayOwner) -> None:
        self.client = client
        self.owner = owner
        self.view = ReplayView(client.scene, owner.config, point_size=owner.config.map_point_size)
        self._lock = threading.RLock()
        self._playing = threading.Event()
        self._closed = threading.Event()
        self._player: threading.Thread | None = None
        gui = client.gui
        with gui.add_folder("Replay", order=2, expand_by_default=True) as self.folder:
            self.mission = gui.add_dropdown("Past mission", (NONE,), initial_value=NONE)
            self.refresh_btn = gui.add_button("Refresh missions")
            self.open_btn = gui.add_button("Open replay")
            self.play_btn = gui.add_button("Play", disabled=True)
            self.time = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.1, initial_value=0.0, disabled=True)
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
            self.close_btn = gui.add_button("Close replay", disabled=True)
            self.status = gui.add_markdown("")
        self.refresh_btn.on_click(lambda _: self.refresh())
        self.open_btn.on_click(lambda _: self.open(self.mission.value))
        self.play_btn.on_click(lambda _: self.toggle_play())
        self.close_btn.on_click(lambda _: self.close())
        self.time.on_update(lambda _: self.seek(float(self.time.value)))
        self.refresh()

    def refresh(self) -> None:
        ids = self.owner.replayable_missions()
        options = tuple(ids) if ids else (NONE,)
        self.mission.options = options
        if self.mission.value not in options:
            self.mission.value = options[-1]

    def open(self, mission_id: str) -> bool:
        """Load a past mission's timeline, hide the live clouds, frame the flight, show t = 0."""
        if mission_id == NONE:
            self.status.content = "No past mission to replay yet."
            return False
        self.pause()
        self.status.content = f"Loading the flight of {html.escape(mission_id)}..."
        try:
            replay = self.owner.load_replay(mission_id)
        except (LookupError, ValueError, OSError) as exc:
            self.status.content = f"Cannot replay {html.escape(mission_id)}: {html.escape(str(exc))}"
            return False
        with self._lock:
            self.view.load(replay)
            self.owner.replay_started(self.client.client_id)
            self.time.max = max(round(replay.duration, 1), 0.1)
            self.time.disabled = self.play_btn.disabled = self.close_btn.disabled = False
            if float(self.time.value) != 0.0:
                self.time.value = 0.0  # redraws through seek
            else:
                self.seek(0.0)
        box = self.view.bounds()
        if box is not None:
            position, look_at = frame_camera(*box)
            self.client.camera.position = position
            self.client.camera.look_at = look_at
        note = f" ({replay.unreadable_scans} stored scans could not be read)" if replay.unreadable_scans else ""
        self.client.add_notification(
            f"Replay of {mission_id} open", f"{replay.duration:.1f} s of flight{note}", color="blue"
        )
        return True

    def seek(self, t: float) -> dict[str, Any]:
        """Show the state at ``t`` seconds and say it in the panel; returns :meth:`describe`."""
        with self._lock:
            if self.view.replay is None:
                return self.describe()
            frame = self.view.show(t)
            replay = self.view.replay
            where = "; ".join(f"{u} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m" for u, p in frame.poses.items())
            self.status.content = (
                f"**{html.escape(replay.mission_id)}**: t = {frame.t:.1f} s of {replay.duration:.1f} s; "
                f"{self.view.points_shown:,} points; {frame.done} of {replay.tasks} tasks done; {html.escape(where)}"
            )
            return self.describe()

    # -- playing ---------------------------------------------------------------------
    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def toggle_play(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.play()

    def play(self) -> None:
        """Advance the slider in real time times the speed until the end (or Pause)."""
        if self.view.replay is None:
            return
        if float(self.time.value) >= float(self.time.max):
            self.time.value = 0.0
        self._playing.set()
        self.play_btn.label = "Pause"
        if self._player is None or not self._player.is_alive():
            self._player = threading.Thread(target=self._play_loop, name="replay-player", daemon=True)
            self._player.start()

    def pause(self) -> None:
        self._playing.clear()
        self.play_btn.label = "Play"

    def _play_loop(self) -> None:
        # The time is kept here at full precision (the slider holds it rounded to its 0.1 s
        # step, which would make slow speeds stall or jump); a drag while playing moves it.
        t = float(self.time.value)
        shown = round(t, 1)
        last = time.monotonic()
        while self._playing.is_set() and not self._closed.is_set():
            time.sleep(PLAY_PERIOD_S)
            now = time.monotonic()
            try:
                if float(self.time.value) != shown:  # the operator moved the slider meanwhile
                    t = float(self.time.value)
                end = float(self.time.max)
                t = min(t + (now - last) * float(self.speed.value.rstrip("x")), end)
                shown = round(t, 1)
                self.time.value = shown  # redraws through seek
            except Exception:
                log.exception("replay playback failed")
                break
            last = now
            if t >= end:
                break
        self.pause()

    def close(self) -> None:
        """Close the replay: its drawings go, the live clouds come back."""
        self.pause()
        with self._lock:
            self.view.clear()
            self.owner.replay_ended(self.client.client_id)
            self.time.disabled = self.play_btn.disabled = self.close_btn.disabled = True
            self.status.content = "Replay closed."

    def stop(self) -> None:
        """The client went away: stop playing (its scene goes with it)."""
        self._closed.set()
        self._playing.clear()

    def describe(self) -> dict[str, Any]:
        return {
            **self.view.describe(),
            "playing": self.playing,
            "speed": self.speed.value,
            "live_clouds_shown": self.owner.live_clouds_shown,
            "live_clouds_switch": self.owner.live_clouds_visible,
        }
