"""The operator UI inside the server's FastAPI app: the dashboard and the embedded 3-D scene.

:func:`attach` is the one call the app factory makes. It mounts the static dashboard at
``/app/`` (and ``/`` redirects there), adds ``/ui/whoami``, and embeds
the viser scene through the token-checked proxy of :mod:`web.scene.proxy`. The scene starts
on first use (so apps that never show it never start viser) and is fed from the runtime:
UAV poses at 5 Hz, node states and planned paths from the live mission, and the live
LiDAR clouds incrementally (each new voxel of a UAV's cloud is sent once).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.responses import RedirectResponse
from fastapi.staticfiles import StaticFiles

from web.scene.config import SceneConfig
from web.scene.map_source import FINAL_STATES, completed_with_maps, mission_map, odom_to_world
from web.scene.proxy import ViewRegistry, scene_router
from web.scene.replay import MissionReplay
from web.scene.server import SceneServer

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
FEED_PERIOD_S = 0.2
SLOW_EVERY = 3


class OperatorUi:
    """The UI's state inside one app: the lazily started scene and its live feed.

    Args:
        runtime: the server's :class:`web.runtime.Runtime` (read as documented there).
        config: scene settings.
    """

    def __init__(self, runtime: Any, config: SceneConfig | None = None) -> None:
        self.runtime = runtime
        self.config = config or SceneConfig()
        self.views = ViewRegistry()
        self._scene: SceneServer | None = None
        self._start_lock = threading.Lock()
        self._feed: asyncio.Task[None] | None = None
        self._sent_voxels: dict[tuple[str, str], set[int]] = {}
        self._cloud_key: str | None = None
        self._last_paths: dict[str, tuple[str, ...]] = {}
        self._last_pose: dict[str, tuple[float, ...]] = {}

    # -- auth --------------------------------------------------------------------
    def authorise(self, token: str) -> str | None:
        from web.auth import role_of

        return role_of(self.runtime.settings, token)

    def role_from_request(self, request: Request) -> str:
        scheme, _, token = request.headers.get("authorization", "").partition(" ")
        if scheme.lower() != "bearer" or not token:
            raise HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})
        role = self.authorise(token.strip())
        if role is None:
            raise HTTPException(401, "invalid token", headers={"WWW-Authenticate": "Bearer"})
        return role

    # -- scene -------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._scene is not None

    def scene(self) -> SceneServer:
        """The scene server, started on first call (thread-safe)."""
        with self._start_lock:
            if self._scene is None:
                rt = self.runtime
                scene = SceneServer(rt.scenario, config=self.config, editor=rt.editor, call_in_app=self._call_in_app)
                scene.save_fn = rt.save_scenario
                scene.list_maps = lambda: completed_with_maps(self.runtime)
                scene.load_map_fn = lambda mid: mission_map(self.runtime, mid)
                scene.stored_file_fn = self._stored_file
                scene.list_replays = self._replayable
                scene.load_replay_fn = self._load_replay
                scene.start()
                self._scene = scene
                loop = getattr(rt, "loop", None)
                if loop is not None:
                    loop.call_soon_threadsafe(self._start_feed)
            return self._scene

    def _stored_file(self, mission_id: str, name: str) -> Path | None:
        mm = self.runtime.stored_map(mission_id)
        return None if mm is None else mm.files.get(name)

    def _replayable(self) -> list[str]:
        """Every ended mission of the database (earlier runs included), oldest first."""
        return [r.id for r in self.runtime.store.missions() if str(getattr(r.state, "value", r.state)) in FINAL_STATES]

    def _load_replay(self, mission_id: str) -> MissionReplay:
        """A mission's timeline from the store and the scan log; unreadable scans are announced."""
        replay = MissionReplay.load(self.runtime.store, self.runtime.scanlog, mission_id)
        if replay.unreadable_scans:
            n = replay.unreadable_scans
            self._call_in_app(
                lambda: self.runtime.bus.publish(
                    "scans_unreadable",
                    mission_id,
                    None,
                    scans=n,
                    message=f"the replay of {mission_id} lacks {n} stored scans that could not be read",
                )
            )
        return replay

    def _call_in_app(self, fn: Any) -> Any:
        """Run ``fn`` on the app's event loop (where the runtime's state lives) and wait."""
        loop = getattr(self.runtime, "loop", None)
        if loop is None or not loop.is_running():
            return fn()
        try:
            if asyncio.get_running_loop() is loop:
                return fn()
        except RuntimeError:
            pass

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), loop).result(timeout=30)

    def _start_feed(self) -> None:
        if self._feed is None:
            self._feed = asyncio.get_running_loop().create_task(self._feed_loop(), name="ui-scene-feed")

    async def stop(self) -> None:
        if self._feed is not None:
            self._feed.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._feed
            self._feed = None
        if self._scene is not None:
            await asyncio.to_thread(self._scene.stop)
            self._scene = None

    # -- live feed ---------------------------------------------------------------
    async def _feed_loop(self) -> None:
        tick = 0
        while True:
            await asyncio.sleep(FEED_PERIOD_S)
            scene = self._scene
            if scene is None:
                continue
            try:
                self.push_poses(scene)
                if tick % SLOW_EVERY == 0:
                    self.push_mission(scene)
                    await asyncio.to_thread(self.push_clouds, scene)
            except Exception:
                log.exception("scene feed failed")
            tick += 1

    def push_poses(self, scene: SceneServer) -> None:
        for uav_id, live in list(self.runtime.live.items()):
            t = live.telemetry
            if t is None:
                continue
            pose = (*t.position, t.yaw)
            if self._last_pose.get(uav_id) != pose:
                self._last_pose[uav_id] = pose
                scene.update_uav(uav_id, tuple(t.position), float(t.yaw))

    def push_mission(self, scene: SceneServer) -> None:
        m = self.runtime.active
        states: dict[str, str] = {n.id: "free" for n in self.runtime.scenario.graph.nodes}
        paths: dict[str, tuple[str, ...]] = {}
        if m is not None:
            for task in m.tasks.values():
                if task.status == "done":
                    states[task.node] = "visited"
                elif task.uav is not None and states.get(task.node) != "visited":
                    states[task.node] = "assigned"
            for a in m.open_assignments():
                reached = len(a.reached)
                paths[a.uav] = tuple(a.nodes[max(reached - 1, 0) :] if reached else a.nodes)
        scene.set_node_states(states)
        for uav_id in {*paths, *self._last_paths}:
            nodes = paths.get(uav_id, ())
            if self._last_paths.get(uav_id) != nodes:
                self._last_paths[uav_id] = nodes
                scene.set_path(uav_id, list(nodes))

    def push_clouds(self, scene: SceneServer) -> int:
        """Send each UAV's new voxels (never re-sent) to its live cloud; returns points sent."""
        m = self.runtime.active
        key = m.id if m is not None else "unassigned"
        if m is not None and key != self._cloud_key:
            # Live clouds are per mission: the last mission's must not stay drawn into the next.
            if self._cloud_key is not None:
                scene.clear_scans()
            self._sent_voxels = {k: v for k, v in self._sent_voxels.items() if k[0] == key}
            self._cloud_key = key
        builder = self.runtime.maps.get(key)
        if builder is None:
            return 0
        sent = 0
        voxel = float(builder.voxel_size)
        for uav_id in builder.uav_ids():
            pts = builder.cloud(uav_id)
            if len(pts) == 0:
                continue
            ijk = np.floor(pts / voxel).astype(np.int64)
            keys = (ijk[:, 0] & 0x1FFFFF) | ((ijk[:, 1] & 0x1FFFFF) << 21) | ((ijk[:, 2] & 0x1FFFFF) << 42)
            seen = self._sent_voxels.setdefault((key, uav_id), set())
            fresh = np.fromiter((k not in seen for k in keys.tolist()), dtype=bool, count=len(keys))
            if not fresh.any():
                continue
            seen.update(keys[fresh].tolist())
            scenario = m.scenario if m is not None else self.runtime.scenario
            sent += scene.add_scan(uav_id, odom_to_world(scenario, uav_id, pts[fresh]))
        return sent


def _stop_with_app(app: FastAPI, ui: OperatorUi) -> None:
    """Wrap the app's lifespan so the scene (viser thread, feed task) stops with the app."""
    inner = app.router.lifespan_context

    @contextlib.asynccontextmanager
    async def lifespan(a: Any) -> AsyncIterator[Any]:
        async with inner(a) as state:
            try:
                yield state
            finally:
                await ui.stop()

    app.router.lifespan_context = lifespan


def attach(app: FastAPI, runtime: Any, config: SceneConfig | None = None) -> OperatorUi:
    """Mount the dashboard and the embedded 3-D scene on ``app``.

    Args:
        app: the server's FastAPI app.
        runtime: its :class:`web.runtime.Runtime`.
        config: scene settings.

    Returns:
        The UI object (also at ``app.state.ui``); ``await ui.stop()`` on shutdown.
    """
    ui = OperatorUi(runtime, config)
    app.state.ui = ui
    router = APIRouter()

    @router.get("/ui/whoami", tags=["ui"])
    def whoami(request: Request) -> dict[str, str]:
        """The role of the caller's token (``operator`` or ``viewer``)."""
        return {"role": ui.role_from_request(request)}

    app.include_router(router)
    _stop_with_app(app, ui)
    app.include_router(scene_router(ui.scene, ui.authorise, ui.views))
    app.mount("/app", StaticFiles(directory=STATIC_DIR, html=True), name="dashboard")
    if not any(getattr(r, "path", None) == "/" for r in app.routes):

        @app.get("/", include_in_schema=False)
        def root() -> RedirectResponse:
            return RedirectResponse("/app/")

    return ui
