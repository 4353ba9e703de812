"""The SQLite store: WAL mode, round trips of every record, durability across reopen."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from gcs.mission.records import (
    AssignmentRecord,
    Event,
    MissionRecord,
    MissionState,
    TaskRecord,
    TelemetrySummary,
    UavRecord,
)
from gcs.store import SqliteStore, Store, scenario_hash


@pytest.fixture
def store(tmp_path: Path) -> SqliteStore:
    return SqliteStore(tmp_path / "sub" / "gcs.db")


def _mission(store: Store) -> MissionRecord:
    sid = store.add_scenario("s", {"name": "s", "x": [1, 2]}, "/tmp/s.json")
    rec = MissionRecord("m1", sid, "mapping", "mapping", "greedy", created=1.0, updated=1.0, requested_allocator="gat")
    store.save_mission(rec)
    return rec


def test_wal_mode_and_interface(store: SqliteStore) -> None:
    assert isinstance(store, Store)
    assert store.journal_mode == "wal"
    assert Path(store.path).with_name("gcs.db-wal").exists() or Path(store.path).exists()


def test_scenarios_are_content_addressed(store: SqliteStore) -> None:
    a = store.add_scenario("s", {"b": 1, "a": 2})
    b = store.add_scenario("s again", {"a": 2, "b": 1})
    assert a == b == scenario_hash({"a": 2, "b": 1})
    assert store.scenario(a) == {"a": 2, "b": 1}
    with pytest.raises(KeyError):
        store.scenario("nope")


def test_mission_round_trip_and_state(store: SqliteStore) -> None:
    rec = _mission(store)
    assert store.mission("m1") == rec
    rec.state, rec.updated = MissionState.RUNNING, 2.0
    store.save_mission(rec)
    assert store.mission("m1").state == MissionState.RUNNING
    assert [m.id for m in store.missions((MissionState.RUNNING,))] == ["m1"]
    assert store.missions((MissionState.DRAFT,)) == []
    assert store.mission("m1").requested_allocator == "gat"


def test_tasks_assignments_uavs_round_trip(store: SqliteStore) -> None:
    _mission(store)
    tasks = [
        TaskRecord("T2", "T2", order=1),
        TaskRecord("D1#1", "D1", "delivery", "done", "uav1", 3, True, 5.0, 0.2, 9.0, 0),
    ]
    for t in tasks:
        store.save_task("m1", t)
    assert store.tasks("m1") == [tasks[1], tasks[0]]
    a = AssignmentRecord(
        3, "uav1", "D1#1", "delivery", ["H1", "W1", "D1"], "done", '{"x":1}', 1.0, 2.0, ["W1"], 1.5, True
    )
    store.save_assignment("m1", a)
    a.reached.append("D1")
    store.save_assignment("m1", a)
    assert store.assignments("m1") == [a]
    assert store.assignments("m1", "uav2") == []
    u = UavRecord("uav1", "D1", "landing", True, 4.2, 3, "")
    store.save_uav("m1", u)
    assert store.uavs("m1") == [u]


def test_events_ordered_and_filtered(store: SqliteStore) -> None:
    _mission(store)
    seqs = [store.add_event(Event(float(i), "k" if i % 2 else "j", "m1", "uav1", {"i": i})) for i in range(6)]
    assert seqs == sorted(seqs)
    got = store.events("m1", since=seqs[1])
    assert [e.data["i"] for e in got] == [2, 3, 4, 5]
    assert [e.data["i"] for e in store.events(kind="k")] == [1, 3, 5]
    assert store.events("other") == []


def test_telemetry_summary_upsert(store: SqliteStore) -> None:
    s = TelemetrySummary("uav1", "m1", 10, 0.0, 1.0, (1.0, 2.0, 3.0), 0.8, 0.6, 3.2)
    store.save_telemetry(s)
    s.count = 20
    store.save_telemetry(s)
    assert store.telemetry("m1") == [s]
    assert store.telemetry("m2") == []


def test_durable_across_reopen(tmp_path: Path) -> None:
    path = tmp_path / "gcs.db"
    s1 = SqliteStore(path)
    _mission(s1)
    s1.save_task("m1", TaskRecord("T1", "T1", status="done", uav="uav2"))
    s1.add_event(Event(1.0, "task_completed", "m1", "uav2", {"task": "T1"}))
    s1.close()
    s2 = SqliteStore(path)
    assert s2.tasks("m1")[0].status == "done"
    assert s2.events("m1")[0].data == {"task": "T1"}
    assert s2.dump("m1")["mission"]["id"] == "m1"


def test_schema_mismatch_refused(tmp_path: Path) -> None:
    path = tmp_path / "gcs.db"
    SqliteStore(path).close()
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value='99' WHERE key='schema'")
    db.commit()
    db.close()
    with pytest.raises(RuntimeError, match="schema 99"):
        SqliteStore(path)


def test_schema_1_database_gains_the_method_column_in_place(tmp_path: Path) -> None:
    """A database written before assignments recorded their method opens, keeps its rows, and stores methods."""
    path = tmp_path / "gcs.db"
    s1 = SqliteStore(path)
    _mission(s1)
    s1.save_assignment("m1", AssignmentRecord(1, "uav1", "T1", "task", ["H1", "T1"], method="exact"))
    s1.close()
    db = sqlite3.connect(path)  # make it a schema-1 file: no method column
    db.execute("ALTER TABLE assignments DROP COLUMN method")
    db.execute("UPDATE meta SET value='1' WHERE key='schema'")
    db.commit()
    db.close()
    s2 = SqliteStore(path)
    (old,) = s2.assignments("m1")
    assert old.nodes == ["H1", "T1"] and old.method is None
    s2.save_assignment("m1", AssignmentRecord(2, "uav2", "T2", "task", ["H2", "T2"], method="gat+ls"))
    s2.close()
    s3 = SqliteStore(path)
    assert [a.method for a in s3.assignments("m1")] == [None, "gat+ls"]
    assert s3._all("SELECT value FROM meta WHERE key='schema'") == [("2",)]


def test_bad_synchronous_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="synchronous"):
        SqliteStore(tmp_path / "x.db", synchronous="SOMETIMES")


def test_transaction_groups_and_keeps_writes(tmp_path: Path) -> None:
    path = tmp_path / "gcs.db"
    s = SqliteStore(path)
    _mission(s)
    with s.transaction():
        s.save_task("m1", TaskRecord("T1", "T1"))
        with s.transaction():
            s.add_event(Event(1.0, "a", "m1"))
        other = sqlite3.connect(path)
        assert other.execute("SELECT count(*) FROM tasks").fetchone()[0] == 0  # not committed yet
        other.close()
    with pytest.raises(RuntimeError), s.transaction():
        s.save_task("m1", TaskRecord("T2", "T2"))
        raise RuntimeError("refused after a legitimate update")
    s.close()
    again = SqliteStore(path)
    assert [t.id for t in again.tasks("m1")] == ["T1", "T2"]
    assert len(again.events("m1")) == 1
