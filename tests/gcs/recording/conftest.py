"""A mapping mission flown by scripted UAVs on the real store and scan log, scanning at every node."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from coopsar import protocol as proto
from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.mission.records import Event, TelemetrySummary
from gcs.scanlog import ScanLog
from gcs.store import SqliteStore
from tests.gcs.mission.conftest import Rig


@dataclass
class Recorded:
    """A finished mission on disk: its database, data directory, open store and scan log."""

    db: Path
    data_dir: Path
    store: SqliteStore
    scans: ScanLog
    mission_id: str
    frames: dict[tuple[str, int], proto.ScanFrame]


def fly_with_scans(scenario: Scenario, db: Path, data_dir: Path) -> Recorded:
    """Fly the sapience mapping mission; each UAV stores one scan per node it reaches (server clock)."""
    rig = Rig(scenario, WaypointGraph(scenario), db)
    scans = ScanLog(db, data_dir)
    rng = np.random.default_rng(7)
    frames: dict[tuple[str, int], proto.ScanFrame] = {}
    seqs: dict[str, int] = {}

    def on_event(e: Event) -> None:
        if e.kind != "node_reached" or e.uav_id is None:
            return
        home = scenario.uav(e.uav_id).home.position
        x, y, z = rig.graph.position(e.data["node"]) - np.asarray(home)
        seq = seqs.get(e.uav_id, 0)
        seqs[e.uav_id] = seq + 1
        pts = rng.normal(size=(int(rng.integers(20, 200)), 3)).astype(np.float32)
        frame = proto.ScanFrame(e.uav_id, seq, e.t + 5000.0, (float(x), float(y), float(z), 0.3), pts)
        scans.append("m1", frame, proto.encode_scan(frame), received=e.t)
        frames[(e.uav_id, seq)] = frame

    rig.bus.subscribe(on_event)
    m = rig.mission("mapping")
    fleet = rig.fleet(m)
    fleet.connect_all()
    fleet.deliver(m.start())
    for u in m.uavs:
        fleet.request(u)
    rig.clock.t += 0.5
    rig.bus.publish("no_progress", "m1", "uav1", stalled_s=61.0)  # a warning, for the log level
    fleet.run()
    assert m.state == "completed"
    for i, u in enumerate(m.uavs):  # what the server's telemetry flush writes
        summary = TelemetrySummary(u, "m1", 40 + i, 1000.0, rig.clock.t, (1.0, 2.0, 0.1), 0.8, 0.5, 12.5)
        rig.store.save_telemetry(summary)
    return Recorded(db, data_dir, rig.store, scans, "m1", frames)


@pytest.fixture
def recorded(sapience: Scenario, tmp_path: Path) -> Recorded:
    r = fly_with_scans(sapience, tmp_path / "gcs.db", tmp_path / "data")
    yield r
    r.scans.close()
    r.store.close()
