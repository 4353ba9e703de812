"""The server runtime's scan path on a real SQLite file: a crash between a mission's end and its
merge, and a finished mission's clouds read back after a restart."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from pathlib import Path

import pytest

from coopsar import protocol as proto
from coopsar.scenario import Scenario
from gcs.mission.records import MissionState
from tests.web.conftest import make_settings
from tests.web.test_integration import run_async
from tests.web.test_maps import scan
from web.runtime import Runtime

pytestmark = pytest.mark.integration

POSES = [(0.0, 0.0, 1.0, 0.0), (0.5, 0.0, 1.0, 0.0)]


def fly_and_crash(tmp_path: Path, sapience: Scenario) -> tuple[str, dict[str, int]]:
    """A mission whose scans were stored and which ended, then the process died (no stop())."""
    rt = Runtime(make_settings(tmp_path, mavlink_enabled=False))
    m = rt.create_mission("mapping")
    for uid in ("uav1", "uav2"):
        for seq, pose in enumerate(POSES):
            data = proto.encode_scan(proto.ScanFrame(uid, seq, 0.0, pose, scan(sapience, uid, pose)))
            assert not rt.store_scan(m.id, proto.decode_scan(data), data).duplicate
    points = {u: rt.maps[m.id].point_count(u) for u in ("uav1", "uav2")}
    rt.store.save_mission(dataclasses.replace(m.record, state=MissionState.COMPLETED))
    return m.id, points


def test_merged_map_rebuilt_when_the_crash_came_before_the_merge(tmp_path: Path, sapience: Scenario) -> None:
    mid, points = fly_and_crash(tmp_path, sapience)
    rt = Runtime(make_settings(tmp_path, mavlink_enabled=False))
    assert rt.stored_map(mid) is None and not rt.maps.loaded(mid)
    assert rt._maps_lost_in_crash() == [mid]

    async def serve() -> None:
        await rt.start()
        end = time.time() + 120
        while rt.stored_map(mid) is None and mid not in rt.map_errors and time.time() < end:
            await asyncio.sleep(0.1)
        await rt.stop()

    run_async(serve())
    mm = rt.stored_map(mid)
    assert mm is not None, rt.map_errors
    assert {u: mm.record["points"][u] for u in points} == points
    assert {u: rt.maps[mid].point_count(u) for u in points} == points


def test_finished_mission_clouds_load_on_first_access(tmp_path: Path, sapience: Scenario) -> None:
    mid, points = fly_and_crash(tmp_path, sapience)
    rt = Runtime(make_settings(tmp_path, mavlink_enabled=False))
    assert mid in rt.maps and not rt.maps.loaded(mid)  # not replayed at start-up: it is not live
    assert {u: rt.maps[mid].point_count(u) for u in points} == points
    assert rt.maps.restored[mid].scans == 2 * len(POSES)
    rt.store.close()
