"""Recordings: a mission's MCAP file (Foxglove JSON schemas), built from the store on request."""

from __future__ import annotations

import asyncio
import uuid

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from gcs.recording import UnknownMission, export_mission
from web.auth import Viewer
from web.routes.deps import ERRORS, RuntimeDep

router = APIRouter(prefix="/api", tags=["recordings"], responses=ERRORS)


@router.get(
    "/missions/{mission_id}/recording.mcap",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}},
        404: {"description": "No such mission"},
        422: {},
        503: {},
    },
)
async def recording(mission_id: str, rt: RuntimeDep, _: Viewer) -> FileResponse:
    """The mission's recording as MCAP (events, setpoints, scan poses and point clouds, the graph), for
    Foxglove. Built in a worker thread from the store and the scan log, for any past or live mission."""
    # one file per request (removed once sent): concurrent downloads never share a file
    path = rt.settings.data_dir / "recordings" / f"{uuid.uuid4().hex}.mcap"
    try:
        stats = await asyncio.to_thread(export_mission, rt.store, rt.scanlog, mission_id, path)
    except UnknownMission:
        raise HTTPException(404, f"no mission {mission_id!r} in this database") from None
    except ValueError as exc:
        raise HTTPException(422, f"the recording of {mission_id} cannot be built: {exc}") from None
    except OSError as exc:
        raise HTTPException(503, f"the recording of {mission_id} could not be written: {exc}") from None
    if stats.unreadable_scans:  # the file lacks them: the operator hears why
        rt.bus.publish(
            "scans_unreadable",
            mission_id,
            None,
            scans=stats.unreadable_scans,
            message=f"the recording of {mission_id} lacks {stats.unreadable_scans} stored scans that could not be read",
        )
    return FileResponse(
        path,
        media_type="application/octet-stream",
        filename=f"coopsar_{mission_id}.mcap",
        background=BackgroundTask(path.unlink, missing_ok=True),
    )
