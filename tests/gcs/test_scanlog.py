"""The durable scan log on a real SQLite file and real segment files."""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from coopsar import protocol as proto
from gcs.clouds import MissionClouds
from gcs.mission.records import MissionState  # noqa: F401 - import gcs.mission before gcs.store (import cycle)
from gcs.scanlog import ScanLog, SeqConflict
from gcs.store import SqliteStore


def scan(seq: int, uav: str = "uav1", n: int = 50, seed: int | None = None) -> tuple[proto.ScanFrame, bytes]:
    rng = np.random.default_rng(seq if seed is None else seed)
    pts = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    data = proto.encode_scan(proto.ScanFrame(uav, seq, 1.0, (0.0, 0.0, 1.0, 0.0), pts))
    return proto.decode_scan(data), data


def test_stored_scans_replay_after_reopen_in_seq_order(tmp_path: Path) -> None:
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    for seq in (5, 3, 2**40):
        assert not log.append("m0001", *scan(seq)).duplicate
    log.append("m0001", *scan(1, "uav2"))
    log.close()  # a new process: nothing in memory
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    got = [(f.uav_id, f.seq) for f in log.replay("m0001")]
    assert got == [("uav1", 3), ("uav1", 5), ("uav1", 2**40), ("uav2", 1)]
    original = scan(5)[0].points
    np.testing.assert_array_equal(next(f for f in log.replay("m0001") if f.seq == 5).points, original)
    assert log.missions() == ["m0001"] and log.count("m0001") == 4 and log.count("m0001", "uav2") == 1
    log.close()


def test_index_shares_the_server_database(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "gcs.db")
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    log.append("m0001", *scan(1))
    assert store._all("SELECT COUNT(*) FROM scan_index")[0][0] == 1
    assert (tmp_path / "data" / "scans" / "m0001" / "uav1.seg").is_file()
    log.close()
    store.close()


def test_duplicates_and_seq_conflicts_survive_a_restart(tmp_path: Path) -> None:
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    log.append("m0001", *scan(7))
    log.close()
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    assert log.append("m0001", *scan(7)).duplicate  # the same frame sent again
    with pytest.raises(SeqConflict, match="seq 7 of uav1"):
        log.append("m0001", *scan(7, seed=99))  # a different scan under a used number
    assert not log.append("m0002", *scan(7)).duplicate  # the key includes the mission
    assert log.count("m0001") == 1 and len(list(log.replay("m0001"))) == 1
    log.close()


def test_unindexed_tail_and_corrupt_rows(tmp_path: Path) -> None:
    """A crash between the frame write and the index commit leaves bytes no row names: ignored.
    A frame whose bytes changed on disk fails its CRC: skipped and counted, the rest replays."""
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    log.append("m0001", *scan(1))
    log.append("m0001", *scan(2))
    log.close()
    seg = tmp_path / "data" / "scans" / "m0001" / "uav1.seg"
    with seg.open("ab") as f:
        f.write(scan(3)[1][:100])  # torn, never indexed
    raw = bytearray(seg.read_bytes())
    raw[proto.SCAN_HEADER_BYTES + 10] ^= 0xFF  # inside scan 1's frame
    seg.write_bytes(bytes(raw))
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    stats: list = []
    assert [f.seq for f in log.replay("m0001", stats)] == [2]
    assert (stats[0].scans, stats[0].unreadable) == (1, 1)
    assert not log.append("m0001", *scan(3)).duplicate  # the torn scan is stored when re-sent
    assert [f.seq for f in log.replay("m0001")] == [2, 3]
    log.close()


def test_mission_clouds_rebuild_from_disk(tmp_path: Path) -> None:
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    clouds = MissionClouds(log)
    for seq in range(20):
        f, data = scan(seq, n=200)
        log.append("m0001", f, data)
        clouds.builder("m0001").add_scan(f.uav_id, f.seq, f.pose, f.points, check_seq=False)
    before = clouds["m0001"].point_count("uav1")
    log.close()
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    again = MissionClouds(log)
    assert "m0001" in again and list(again) == ["m0001"] and not again.loaded("m0001")
    assert before > 1000 and again["m0001"].point_count("uav1") == before
    assert again.restored["m0001"].scans == 20
    assert "m0002" not in again and again.get("m0002") is None
    log.close()


def test_bad_synchronous_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="synchronous"):
        ScanLog(tmp_path / "gcs.db", tmp_path / "data", synchronous="SOMETIMES")


def test_full_sync_still_stores(tmp_path: Path) -> None:
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data", synchronous="FULL")
    assert log.fsync
    log.append("m0001", *scan(1))
    assert log.count("m0001") == 1
    log.close()
    with sqlite3.connect(tmp_path / "gcs.db") as db:
        assert db.execute("SELECT seq FROM scan_index").fetchall() == [(1,)]


def test_received_time_kept_and_an_older_index_gains_the_column(tmp_path: Path) -> None:
    db = tmp_path / "gcs.db"
    with sqlite3.connect(db) as old:  # the index as written before ``received`` existed
        old.execute(
            "CREATE TABLE scan_index (mission_id TEXT NOT NULL, uav_id TEXT NOT NULL, seq INTEGER NOT NULL, "
            "segment TEXT NOT NULL, offset INTEGER NOT NULL, length INTEGER NOT NULL, crc INTEGER NOT NULL, "
            "points INTEGER NOT NULL, PRIMARY KEY (mission_id, uav_id, seq)) WITHOUT ROWID"
        )
    log = ScanLog(db, tmp_path / "data")
    log.append("m0001", *scan(1))
    log.append("m0001", *scan(2), received=1234.5)
    log.append("m0001", *scan(1, "uav2"), received=99.0)
    assert [(f.seq, t) for f, t in log.replay_timed("m0001", uav_id="uav1")] == [(1, None), (2, 1234.5)]
    assert log.uavs("m0001") == ["uav1", "uav2"]
    log.close()


def test_frames_go_to_the_clouds_of_their_sensor_live_and_on_replay(tmp_path: Path) -> None:
    """LiDAR frames build the mission's map clouds, depth frames its depth clouds (the search's),
    when they arrive and when a restarted server replays them; one seq space for both."""
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    clouds = MissionClouds(log)
    for seq in range(12):
        f, data = scan(seq, n=200)
        if seq % 3 == 2:  # every third frame is depth-camera points
            data = proto.encode_scan(dataclasses.replace(f, sensor=proto.SENSOR_DEPTH))
            f = proto.decode_scan(data)
        log.append("m0001", f, data)
        clouds.add("m0001", f)
    lidar, depth = clouds["m0001"].point_count("uav1"), clouds.depth("m0001").point_count("uav1")
    assert 1500 < lidar <= 1600 and 700 < depth <= 800 and clouds["m0001"].stats("uav1").scans == 8
    assert clouds.depth("m0001").stats("uav1").scans == 4
    log.close()
    log = ScanLog(tmp_path / "gcs.db", tmp_path / "data")
    again = MissionClouds(log)
    assert again.depth("m0001").point_count("uav1") == depth  # loads the mission whole
    assert again["m0001"].point_count("uav1") == lidar
    r = again.restored["m0001"]
    assert (r.scans, r.points, r.depth_points) == (12, lidar, depth)
    assert again.depth("m0009").point_count("uav1") == 0  # a mission with nothing: empty
    log.close()
