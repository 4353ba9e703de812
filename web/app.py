"""The FastAPI app factory.

``create_app(settings)`` builds the :class:`web.runtime.Runtime`, includes the routers
and, when the module ``web.ui`` exists, calls ``web.ui.attach(app, runtime)`` so the
dashboard and the 3-D scene mount themselves (see :mod:`web.runtime` for what they may use).
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from coopsar import heap
from coopsar import protocol as proto
from web import errors, openapi, search
from web.durable import DurableAnswers
from web.routes import alerts, live, maps, missions, planner, recordings, scenarios, system, uavs
from web.runtime import Runtime
from web.settings import Settings

log = logging.getLogger(__name__)

DESCRIPTION = f"""
Ground station of coopsar: missions, waypoint graph edits, UAV commands, maps.

Authenticate every call with `Authorization: Bearer <token>`: viewer tokens read,
operator tokens also command. Websockets: `/ws/events` (live events; send
`{{"type": "auth", "token": ...}}` first, never a token in the URL) and
`/ws/uav` (drone link, protocol version {proto.PROTOCOL_VERSION}, see `coopsar.protocol`).
"""


def _warm_mapping(settle_heap: bool) -> None:
    try:
        importlib.import_module("open3d")
    except Exception:  # the merge reports its own import error when it runs
        log.warning("could not preload the map merge (open3d)", exc_info=True)
    if settle_heap:
        log.info("start-up heap settled: %d objects frozen out of the collector", heap.settle())


def create_app(
    settings: Settings, runtime: Runtime | None = None, ui: bool = True, settle_heap: bool = False
) -> FastAPI:
    """Build the app.

    Args:
        settings: configuration (tokens must be set: nothing is served unauthenticated).
        runtime: an existing runtime (tests); default one built from ``settings``.
        ui: mount ``web.ui`` when it exists.
        settle_heap: once started, freeze the start-up heap out of the garbage collector
            (:func:`coopsar.heap.settle`). For the server's own process: it affects the
            whole process, so a test running a server in a thread leaves it off.
    """
    rt = runtime or Runtime(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await rt.start()
        # open3d takes over a second to import; load it now, off the event loop, rather
        # than inside the first mission-end map merge.
        threading.Thread(target=_warm_mapping, args=(settle_heap,), name="warm-open3d", daemon=True).start()
        try:
            yield
        finally:
            await rt.stop()

    app = FastAPI(title="coopsar ground station", version="1", description=DESCRIPTION, lifespan=lifespan)
    app.state.runtime = rt
    app.add_middleware(DurableAnswers, store=rt.store)  # answers to commands wait for their writes
    errors.install(app)
    openapi.install(app)
    for r in (system, scenarios, recordings, missions, uavs, maps, alerts, live, planner):
        app.include_router(r.router)
    search.attach(app, rt)
    if ui and importlib.util.find_spec("web.ui") is not None:
        importlib.import_module("web.ui").attach(app, rt)
    return app
