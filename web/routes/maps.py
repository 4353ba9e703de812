"""Maps: what each mission's scans built, and a PLY download in the world frame."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from web.auth import Viewer
from web.maps import world_cloud, write_ply
from web.routes.deps import ERRORS, RuntimeDep
from web.runtime import Runtime
from web.schemas import MapInfo

router = APIRouter(prefix="/api", tags=["maps"], responses=ERRORS)


def _info(rt: Runtime, mission_id: str) -> MapInfo:
    b = rt.maps[mission_id]
    uavs = {
        u: {
            "points": b.point_count(u),
            **{k: v for k, v in vars(b.stats(u)).items() if isinstance(v, int | float | str)},
        }
        for u in b.uav_ids()
    }
    return MapInfo(
        mission_id=mission_id,
        uavs=uavs,
        points=sum(b.point_count(u) for u in b.uav_ids()),
        download=f"/api/maps/{mission_id}/map.ply",
    )


@router.get("/maps", response_model=list[MapInfo])
async def list_maps(rt: RuntimeDep, _: Viewer) -> list[MapInfo]:
    """Missions with scans, and their point counts."""
    return [_info(rt, k) for k in sorted(rt.maps)]


@router.get("/maps/{mission_id}", response_model=MapInfo, responses={404: {}})
async def get_map(mission_id: str, rt: RuntimeDep, _: Viewer) -> MapInfo:
    """Point counts and ingest statistics of one mission's map."""
    if mission_id not in rt.maps:
        raise HTTPException(404, f"no scans for mission {mission_id!r}")
    return _info(rt, mission_id)


@router.get(
    "/maps/{mission_id}/map.ply",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: {}},
)
async def download(mission_id: str, rt: RuntimeDep, _: Viewer) -> FileResponse:
    """The mission's map: every UAV's cloud placed by its take-off pose, binary PLY."""
    if mission_id not in rt.maps:
        raise HTTPException(404, f"no scans for mission {mission_id!r}")
    pts, owners = await asyncio.to_thread(world_cloud, rt.maps[mission_id], rt.scenario)
    path = await asyncio.to_thread(write_ply, rt.settings.data_dir / "maps" / f"{mission_id}.ply", pts, owners)
    return FileResponse(path, media_type="application/octet-stream", filename=f"{mission_id}.ply")
