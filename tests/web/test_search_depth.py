"""The depth stream at the ground station: depth frames through the runtime's real scan path
(SQLite index, segment files) reach the store and the search, and never the map.

The blind room's box gets no LiDAR return in the flight (:mod:`tests.gcs.search.blind`):
the live pass and the final pass find it from the depth points; the merged map, its point
count and its accuracy are those of the LiDAR frames alone; a restarted server routes the
stored frames by sensor again."""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from coopsar import protocol as proto
from coopsar.depthcloud import DepthPointsConfig
from coopsar.scenario import parse_scenario
from gcs.mapping.export import read_cloud
from gcs.mapping.ingest import MapBuilder
from gcs.mapping.simulate import fly
from tests.gcs.search.blind import blind_room
from tests.web.conftest import make_settings
from tests.web.test_integration import run_async
from web.routes.maps import _info
from web.runtime import Runtime
from web.search import SearchService

pytestmark = pytest.mark.integration


def _serve(tmp_path: Path, scenario_file: Path, with_depth: bool) -> tuple[Runtime, str, dict]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    rt = Runtime(make_settings(tmp_path, scenario=scenario_file, mavlink_enabled=False))
    svc = SearchService(rt)
    rt.bus.subscribe(svc.on_event)
    m = rt.create_mission("mapping")
    frames = list(fly(rt.scenario, 0, depth=DepthPointsConfig() if with_depth else None))
    for s in frames:
        data = proto.encode_scan(proto.ScanFrame(s.uav_id, s.seq, s.t, s.pose, s.points, s.sensor))
        assert not rt.store_scan(m.id, proto.decode_scan(data), data).duplicate
    stored = rt.scanlog.count(m.id)
    listed: list[dict] = []
    info: dict = {}

    async def serve() -> None:
        await rt.start()
        await svc.live_pass(m.id)
        await rt.build_map(m.id)  # map_built: the service runs the final pass
        if not with_depth:  # nothing to wait for: run the final pass here, to its end
            await svc.final_pass(m.id)
        end = time.time() + 60
        while with_depth and not any(t["on_final_map"] for t in svc.targets(m.id)) and time.time() < end:
            await asyncio.sleep(0.1)
        await asyncio.sleep(0.3)
        listed.extend(svc.targets(m.id))
        info.update(_info(rt, m.id).uavs["uav1"])  # GET /api/maps/{id}: what the demo's accounting reads
        await rt.stop()

    run_async(serve())
    out = tmp_path / "data" / "maps" / m.id
    merge = json.loads((out / "merge.json").read_text())
    cloud = read_cloud(out / "merged.ply")
    return (
        rt,
        m.id,
        {"frames": frames, "merge": merge, "stored": stored, "targets": listed, "cloud": cloud, "info": info},
    )


def test_depth_frames_reach_the_store_and_the_search_but_not_the_map(tmp_path: Path) -> None:
    path = tmp_path / "blind.json"
    path.write_text(json.dumps(blind_room()))
    box = parse_scenario(blind_room()).targets[0]
    rt, mid, run = _serve(tmp_path / "both", path, with_depth=True)
    frames = run["frames"]
    depth = [f for f in frames if f.sensor == proto.SENSOR_DEPTH]
    assert depth and run["stored"] == len(frames)  # every frame stored, one seq space
    lidar_only = MapBuilder()
    for f in frames:
        if f.sensor == proto.SENSOR_LIDAR:
            lidar_only.add_scan(f.uav_id, f.seq, f.pose, f.points)
    assert rt.maps[mid].point_count("uav1") == lidar_only.point_count("uav1")  # the map's clouds: LiDAR
    assert rt.maps.depth(mid).point_count("uav1") > 1000  # the search's: depth
    info = run["info"]
    assert (info["scans"], info["depth_scans"], info["stored"]) == (len(frames) - len(depth), len(depth), len(frames))
    assert info["points"] == lidar_only.point_count("uav1") and info["depth_points"] > 1000
    (found,) = run["targets"]
    assert found["kind"] == "box" and found["seen_by"] == ["uav1"] and found["on_final_map"]
    assert math.dist(found["position"], box.position) < 0.1

    # the same flight without the depth stream: the same map, and nothing found
    _, _, run0 = _serve(tmp_path / "lidar", path, with_depth=False)
    for key in ("points", "frames"):
        assert run["merge"][key] == run0["merge"][key]
    np.testing.assert_array_equal(run["cloud"], run0["cloud"])  # merged.ply: the same points
    assert run0["targets"] == []

    # a restart rebuilds both clouds from the stored frames, each by its sensor
    rt2 = Runtime(make_settings(tmp_path / "both", scenario=path, mavlink_enabled=False))
    assert rt2.maps[mid].point_count("uav1") == lidar_only.point_count("uav1")
    assert rt2.maps.depth(mid).point_count("uav1") == rt.maps.depth(mid).point_count("uav1")
    rt2.store.close()
