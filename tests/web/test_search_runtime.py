"""The server's search end to end: simulated VLP-16 scans of sapience (with its targets) stored
through the runtime's scan path (real SQLite file), a live pass on the mission's clouds, the
mission-end merge, and the final pass it triggers; everything lands in the store as events."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from coopsar import protocol as proto
from coopsar.scenario import Scenario
from gcs.mapping.simulate import fly
from tests.web.conftest import make_settings
from tests.web.test_integration import run_async
from web.runtime import Runtime
from web.search import SearchService

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_live_and_final_passes_find_sapience_targets(tmp_path: Path, sapience: Scenario) -> None:
    rt = Runtime(make_settings(tmp_path, mavlink_enabled=False))
    svc = SearchService(rt)
    rt.bus.subscribe(svc.on_event)
    m = rt.create_mission("mapping")
    for s in fly(sapience, 0):
        data = proto.encode_scan(proto.ScanFrame(s.uav_id, s.seq, 0.0, s.pose, s.points))
        rt.store_scan(m.id, proto.decode_scan(data), data)

    async def serve() -> None:
        await rt.start()
        await svc.live_pass(m.id)
        await rt.build_map(m.id)  # publishes map_built: the service runs the final pass
        end = time.time() + 120
        while not any(t["on_final_map"] for t in svc.targets(m.id)) and time.time() < end:
            await asyncio.sleep(0.2)
        await asyncio.sleep(0.5)
        await rt.stop()

    run_async(serve())
    rt2 = Runtime(make_settings(tmp_path, mavlink_enabled=False))  # the list comes back from the file
    listed = SearchService(rt2).targets(m.id)
    rt2.store.close()
    live_found = [t for t in listed if t["seen_by"]]
    assert live_found, "the live pass found nothing"
    final = [t for t in listed if t["on_final_map"]]
    assert len(final) == 8 and len(listed) == 8, [(t["id"], t["position"], t["on_final_map"]) for t in listed]
    for tg in sapience.targets:
        near = min(final, key=lambda t: math.dist(t["position"], tg.position))
        assert near["kind"] == tg.kind and math.dist(near["position"], tg.position) < 0.15
