"""The store's writer thread (``gcs.store_writer``) on a real SQLite file: batching and the durability contract.

The writer is held mid-batch by taking the connection lock it commits under, so what
may and may not have happened before a commit is checked without timing assumptions.
"""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest

from gcs.mission.records import Event, MissionRecord, MissionState, TaskRecord
from gcs.store import SqliteStore


@pytest.fixture
def store(tmp_path: Path):
    s = SqliteStore(tmp_path / "gcs.db")
    sid = s.add_scenario("x", {"a": 1})
    s.save_mission(MissionRecord("m1", sid, "mapping", "mapping", "greedy", MissionState.RUNNING, 1.0, 1.0))
    s.flush()
    yield s
    s.close()


def _seqs_on_disk(store: SqliteStore) -> set[int]:
    other = sqlite3.connect(store.path)
    try:
        return {r[0] for r in other.execute("SELECT seq FROM events")}
    finally:
        other.close()


def test_a_callback_runs_only_after_its_writes_are_committed(store: SqliteStore) -> None:
    async def main() -> tuple[list[str], bool]:
        ran: list[str] = []
        with store._db_lock:  # the writer cannot commit while this is held
            e = Event(1.0, "assignment", "m1", "uav1", {"assignment_id": 1})
            store.add_event(e)
            store.when_written(lambda: ran.append("ack"))
            await asyncio.sleep(0.2)
            before = list(ran)
            assert e.seq not in _seqs_on_disk(store)
        await store.written()
        return before + ran, e.seq in _seqs_on_disk(store)

    order, stored = asyncio.run(main())
    assert order == ["ack"], "the acknowledgement ran before the commit"
    assert stored


def test_writes_queued_together_commit_in_one_batch(store: SqliteStore) -> None:
    b0, u0 = store.writer.batches, store.writer.units
    with store._db_lock:
        for i in range(50):
            store.add_event(Event(float(i), "telemetry_note", "m1", "uav1", {"i": i}))
    store.flush()
    assert store.writer.units - u0 == 50
    assert store.writer.batches - b0 <= 2  # the writer may have taken the first unit before the lock
    assert [e.data["i"] for e in store.events("m1", kind="telemetry_note")] == list(range(50))


def test_callbacks_run_in_the_order_they_were_registered(store: SqliteStore) -> None:
    async def main() -> list[int]:
        ran: list[int] = []
        for i in range(20):
            store.add_event(Event(float(i), "x", "m1"))
            store.when_written(lambda i=i: ran.append(i))
            if i % 5 == 0:
                await asyncio.sleep(0)
        await store.written()
        return ran

    assert asyncio.run(main()) == list(range(20))


def test_a_failed_unit_is_rolled_back_alone_and_reported(store: SqliteStore) -> None:
    errors: list[str] = []
    store.on_error = errors.append

    async def main() -> tuple[list[str], BaseException | None]:
        ran: list[str] = []
        failure: list[BaseException] = []
        with store._db_lock:  # all three units land in one batch
            store.add_event(Event(1.0, "before", "m1"))
            store.when_written(lambda: ran.append("before"))
            store.ack_alert(999_999, 2.0, "operator")  # no such event: a foreign-key failure
            store.when_written(lambda: ran.append("ack"), failure.append)
            store.add_event(Event(3.0, "after", "m1"))
            store.when_written(lambda: ran.append("after"))
        await store.written()
        await asyncio.sleep(0.05)  # the error report is scheduled after the callbacks
        return ran, failure[0] if failure else None

    ran, failure = asyncio.run(main())
    assert ran == ["before", "after"], "the failed unit's acknowledgement must not run"
    assert isinstance(failure, sqlite3.IntegrityError)
    assert [e.kind for e in store.events("m1") if e.kind in ("before", "after")] == ["before", "after"]
    assert store.alert_acks() == {}
    assert len(errors) == 1 and "1 store write(s) not saved" in errors[0] and "IntegrityError" in errors[0]


def test_a_callback_made_inside_a_transaction_waits_for_the_transaction(store: SqliteStore) -> None:
    async def main() -> list[str]:
        seen: list[str] = []

        def check() -> None:
            other = sqlite3.connect(store.path)
            seen.extend(r[0] for r in other.execute("SELECT id FROM tasks"))
            other.close()

        with store.transaction():
            store.save_task("m1", TaskRecord("T1", "T1"))
            store.when_written(check)
            store.save_task("m1", TaskRecord("T2", "T2"))
        await store.written()
        return seen

    assert asyncio.run(main()) == ["T1", "T2"]


def test_event_numbers_continue_after_a_reopen(tmp_path: Path) -> None:
    path = tmp_path / "gcs.db"
    s1 = SqliteStore(path)
    first = [s1.add_event(Event(float(i), "x")) for i in range(3)]
    s1.close()
    s2 = SqliteStore(path)
    later = s2.add_event(Event(9.0, "y"))
    assert first == [1, 2, 3] and later == 4
    assert [e.seq for e in s2.events()] == [1, 2, 3, 4]
    s2.close()


def test_a_closed_store_refuses_writes(tmp_path: Path) -> None:
    s = SqliteStore(tmp_path / "gcs.db")
    s.close()
    with pytest.raises(RuntimeError, match="closed"):
        s.add_event(Event(1.0, "x"))
