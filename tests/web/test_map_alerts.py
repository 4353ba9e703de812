"""A UAV the mission-end merge leaves out is an operator alert, with the merge's reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopsar import protocol as proto
from gcs.mission.records import Event
from tests.web.conftest import make_settings
from tests.web.test_integration import run_async
from web.runtime import Runtime


def _wall(rng: np.random.Generator, x: float) -> np.ndarray:
    """A 4 m x 2 m wall patch ``x`` metres ahead of the sensor, in the body frame."""
    n = 3000
    return np.column_stack([np.full(n, x), rng.uniform(-2.0, 2.0, n), rng.uniform(-1.0, 1.0, n)]).astype(np.float32)


def test_a_uav_left_out_of_the_merged_map_raises_a_warning(tmp_path: Path) -> None:
    rt = Runtime(make_settings(tmp_path, mavlink_enabled=False))
    m = rt.create_mission("mapping")
    rng = np.random.default_rng(0)
    # uav1 sees a wall near its home; uav2's cloud lies 30 m out, nowhere near uav1's.
    for uid, x in (("uav1", 2.0), ("uav2", 30.0)):
        for seq in range(2):
            data = proto.encode_scan(proto.ScanFrame(uid, seq, 0.0, (0.0, 0.0, 1.0, 0.0), _wall(rng, x)))
            rt.store_scan(m.id, proto.decode_scan(data), data)
    seen: list[Event] = []
    rt.bus.subscribe(seen.append)
    mm = run_async(rt.build_map(m.id))
    rt.store.close()
    assert mm.record["frames"]["uav1"]["registered"] and not mm.record["frames"]["uav2"]["registered"]
    alerts = [e for e in seen if e.kind == "map_uav_unregistered"]
    assert [(e.uav_id, e.severity) for e in alerts] == [("uav2", "warning")]
    assert "overlap" in alerts[0].data["reason"]
    assert [e.kind for e in seen].index("map_built") < seen.index(alerts[0])
