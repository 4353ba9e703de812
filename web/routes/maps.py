"""Maps: what each mission's scans built, the merged map (PLY download), and rebuilding it."""

from __future__ import annotations

import asyncio
from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from web.auth import Operator, Viewer
from web.maps import world_cloud, write_ply
from web.routes.deps import ERRORS, RuntimeDep
from web.runtime import Runtime
from web.schemas import MapInfo

router = APIRouter(prefix="/api", tags=["maps"], responses=ERRORS)


async def _loaded(rt: Runtime, mission_ids: list[str]) -> None:
    """Replay the stored scans of missions not yet in memory, off the event loop (can take seconds)."""
    for mid in mission_ids:
        if mid in rt.maps and not rt.maps.loaded(mid):
            await asyncio.to_thread(rt.maps.get, mid)


def _info(rt: Runtime, mission_id: str) -> MapInfo:
    b = rt.maps.get(mission_id)
    uavs: dict[str, dict] = {}
    problem = rt.map_errors.get(mission_id)
    if b is not None:
        depth = rt.maps.depth(mission_id)
        for u in b.uav_ids():
            try:
                stats = {k: v for k, v in vars(b.stats(u)).items() if isinstance(v, int | float | str)}
                # "stored": scans of this UAV in the durable scan log (what was acknowledged),
                # LiDAR and depth frames; "scans"/"points" are the map's (LiDAR), "depth_*" the search's
                seen = u in depth.uav_ids()
                uavs[u] = {
                    "points": b.point_count(u),
                    **stats,
                    "depth_scans": depth.stats(u).scans if seen else 0,
                    "depth_points": depth.point_count(u) if seen else 0,
                    "stored": rt.scanlog.count(mission_id, u),
                }
            except ValueError as exc:
                uavs[u] = {"points": 0, "error": str(exc)}
                problem = problem or f"{u}: {exc}"
    mm = rt.stored_map(mission_id)
    return MapInfo(
        mission_id=mission_id,
        uavs=uavs,
        points=sum(v["points"] for v in uavs.values()),
        download=f"/api/maps/{mission_id}/map.ply",
        merged=mm.record if mm is not None else None,
        error=problem,
        files={name: f"/api/maps/{mission_id}/files/{name}" for name in sorted(mm.files)} if mm is not None else {},
    )


@router.get("/maps", response_model=list[MapInfo])
async def list_maps(rt: RuntimeDep, _: Viewer) -> list[MapInfo]:
    """Missions with scans (this run) or a stored merged map."""
    ids = set(rt.maps)
    maps_dir = rt.settings.data_dir / "maps"
    if maps_dir.is_dir():
        ids |= {p.name for p in maps_dir.iterdir() if (p / "merge.json").is_file()}
    await _loaded(rt, sorted(ids))
    return [_info(rt, k) for k in sorted(ids)]


@router.get("/maps/{mission_id}", response_model=MapInfo, responses={404: {}})
async def get_map(mission_id: str, rt: RuntimeDep, _: Viewer) -> MapInfo:
    """Point counts, ingest statistics and, once merged, the merge record of one mission's map."""
    if mission_id not in rt.maps and rt.stored_map(mission_id) is None:
        raise HTTPException(404, f"no scans or stored map for mission {mission_id!r}")
    await _loaded(rt, [mission_id])
    return _info(rt, mission_id)


@router.post("/maps/{mission_id}/build", response_model=MapInfo, responses={404: {}, 422: {}})
async def build(mission_id: str, rt: RuntimeDep, _: Operator) -> MapInfo:
    """Merge the mission's clouds now (done automatically when a mission ends)."""
    try:
        await rt.build_map(mission_id)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    return _info(rt, mission_id)


@router.get(
    "/maps/{mission_id}/map.ply",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: {}, 422: {}},
)
async def download(mission_id: str, rt: RuntimeDep, _: Viewer) -> FileResponse:
    """The mission's map as binary PLY in the world frame: the merged map once built, else the
    live clouds placed by each UAV's take-off pose."""
    mm = rt.stored_map(mission_id)
    if mm is not None and mm.merged_ply.is_file():
        return FileResponse(mm.merged_ply, media_type="application/octet-stream", filename=f"{mission_id}.ply")
    if mission_id not in rt.maps:
        raise HTTPException(404, f"no scans for mission {mission_id!r}")
    await _loaded(rt, [mission_id])
    try:
        pts, owners = await asyncio.to_thread(world_cloud, rt.maps[mission_id], rt.scenario)
    except ValueError as exc:
        raise HTTPException(422, f"the live map of {mission_id} cannot be exported: {exc}") from None
    path = rt.settings.data_dir / "maps" / f"{mission_id}.live.ply"
    await asyncio.to_thread(write_ply, path, pts, owners)
    return FileResponse(path, media_type="application/octet-stream", filename=f"{mission_id}.live.ply")


MEDIA = {".ply": "application/octet-stream", ".pcd": "application/octet-stream"}


@router.get(
    "/maps/{mission_id}/files/{name}",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: {}},
)
async def map_file(mission_id: str, name: str, rt: RuntimeDep, _: Viewer) -> FileResponse:
    """One file of the stored merged map: ``merged.ply``/``merged.pcd`` (all registered UAVs) or
    ``<uav>.ply``/``<uav>.pcd`` (one UAV's cloud), world frame, metres."""
    mm = rt.stored_map(mission_id)
    if mm is None:
        raise HTTPException(404, f"mission {mission_id!r} has no stored merged map (POST /api/maps/{mission_id}/build)")
    path = mm.files.get(name)
    if path is None or Path(name).suffix not in MEDIA:
        have = ", ".join(sorted(mm.files)) or "none"
        raise HTTPException(404, f"the map of {mission_id} has no file {name!r}; it has: {have}")
    return FileResponse(path, media_type=MEDIA[Path(name).suffix], filename=f"{mission_id}_{name}")
