"""Persistence of scenarios, missions, tasks, assignments, events and telemetry summaries.

:class:`Store` is the interface the mission and the server use; :class:`SqliteStore` fills
it with an embedded SQLite file in WAL mode (readers never block the writer, a crash
loses at most the last transaction). A server database (PostgreSQL...) can fill the same
interface: every method takes and returns the plain records of :mod:`gcs.mission.records`.

Writes leave the caller at once: :class:`SqliteStore` queues them to its writer thread
(:class:`gcs.store_writer.BatchWriter`), which commits what has queued up as one transaction,
so no commit, ``fsync`` or checkpoint runs on the server's event loop. A restart must still
find every completed task that was acknowledged: whoever acknowledges something that
depends on a write waits for it first (:meth:`Store.when_written`, :meth:`Store.written`;
the server sends every drone-link command and every operator answer that way), and reads
wait for the writes before them (read-your-writes). Event sequence numbers are given out
in memory when an event is added (the writer inserts them as they are), so an event has its
``seq`` before it is committed. Telemetry is not stored per message (20 Hz x N UAVs would
dominate the disk); the server keeps a :class:`~gcs.mission.records.TelemetrySummary` per
UAV and flushes it without waiting (nothing is acknowledged on it).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import sqlite3
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from gcs.mission.records import (
    AssignmentRecord,
    Event,
    MissionRecord,
    MissionState,
    TaskRecord,
    TelemetrySummary,
    UavRecord,
)
from gcs.store_writer import BatchWriter, Op

SCHEMA_VERSION = 2
"""1: the first schema; 2: ``assignments.method`` (what chose each task), added in place."""

_MIGRATIONS: dict[int, str] = {1: "ALTER TABLE assignments ADD COLUMN method TEXT"}
"""Schema N -> N+1, applied in order when an older database is opened."""


def scenario_hash(data: dict[str, Any]) -> str:
    """Content id of a scenario: sha256 of its canonical JSON (first 16 hex digits)."""
    canon = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


class Store(ABC):
    """What the ground station persists. All methods are safe to call from one thread at a time."""

    @abstractmethod
    def add_scenario(self, name: str, data: dict[str, Any], path: str | None = None) -> str:
        """Record a scenario used by a mission; returns its content id (idempotent)."""

    @abstractmethod
    def scenario(self, scenario_id: str) -> dict[str, Any]:
        """The scenario JSON of a content id. Raises KeyError when unknown."""

    @abstractmethod
    def save_mission(self, record: MissionRecord) -> None:
        """Insert or update a mission's identity and state."""

    @abstractmethod
    def mission(self, mission_id: str) -> MissionRecord:
        """One mission. Raises KeyError when unknown."""

    @abstractmethod
    def missions(self, states: tuple[MissionState, ...] | None = None) -> list[MissionRecord]:
        """All missions (optionally only those in ``states``), oldest first."""

    @abstractmethod
    def save_task(self, mission_id: str, task: TaskRecord) -> None:
        """Insert or update a task."""

    @abstractmethod
    def tasks(self, mission_id: str) -> list[TaskRecord]:
        """A mission's tasks in their original order."""

    @abstractmethod
    def save_assignment(self, mission_id: str, record: AssignmentRecord) -> None:
        """Insert or update an assignment."""

    @abstractmethod
    def assignments(self, mission_id: str, uav_id: str | None = None) -> list[AssignmentRecord]:
        """A mission's assignments by id (optionally one UAV's)."""

    @abstractmethod
    def save_uav(self, mission_id: str, record: UavRecord) -> None:
        """Insert or update a UAV's standing in a mission."""

    @abstractmethod
    def uavs(self, mission_id: str) -> list[UavRecord]:
        """A mission's UAV records."""

    @abstractmethod
    def add_event(self, event: Event) -> int:
        """Append an event; returns its sequence number (also set on ``event.seq``)."""

    @abstractmethod
    def events(
        self,
        mission_id: str | None = None,
        since: int = 0,
        limit: int = 1000,
        kind: str | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        """Events after sequence ``since``, oldest first (of one ``kind``, or of any of ``kinds``)."""

    @abstractmethod
    def save_telemetry(self, summary: TelemetrySummary) -> None:
        """Insert or update a UAV's telemetry summary (keyed by mission, UAV and source)."""

    @abstractmethod
    def telemetry(self, mission_id: str | None = None) -> list[TelemetrySummary]:
        """Telemetry summaries (of one mission, or all)."""

    def ack_alert(self, seq: int, t: float, by: str, note: str = "") -> None:
        """Record that the alert (event) ``seq`` was acknowledged (idempotent: the first ack stays).

        The default keeps acks in memory; :class:`SqliteStore` persists them.
        """
        acks: dict[int, tuple[float, str, str]] = self.__dict__.setdefault("_acks", {})
        acks.setdefault(seq, (t, by, note))

    def alert_acks(self) -> dict[int, tuple[float, str, str]]:
        """Acknowledged alerts: event seq -> (time, who, note)."""
        return dict(self.__dict__.get("_acks", {}))

    def close(self) -> None:  # noqa: B027 - optional for implementations without resources
        """Release resources."""

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """Group the writes of one handled message into one commit (default: each write commits)."""
        yield

    def when_written(self, done: Callable[[], None], failed: Callable[[BaseException], None] | None = None) -> None:
        """Run ``done`` once every write made so far is durable (default: writes are synchronous, now)."""
        done()

    async def written(self) -> None:  # noqa: B027 - synchronous stores have nothing to wait for
        """Wait until every write made so far is durable (default: already)."""

    def pending(self) -> bool:
        """Whether a write made so far is not yet durable (default: never)."""
        return False


_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS scenarios (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, path TEXT, data TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY, scenario_id TEXT NOT NULL REFERENCES scenarios(id), name TEXT NOT NULL,
    kind TEXT NOT NULL, allocator TEXT NOT NULL, requested_allocator TEXT NOT NULL, state TEXT NOT NULL,
    created REAL NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
    mission_id TEXT NOT NULL REFERENCES missions(id), id TEXT NOT NULL, ord INTEGER NOT NULL,
    node TEXT NOT NULL, kind TEXT NOT NULL, status TEXT NOT NULL, uav TEXT, assignment_id INTEGER,
    sync INTEGER NOT NULL, land_duration_s REAL NOT NULL, landing_height REAL, done_at REAL,
    PRIMARY KEY (mission_id, id));
CREATE TABLE IF NOT EXISTS assignments (
    mission_id TEXT NOT NULL REFERENCES missions(id), id INTEGER NOT NULL, uav TEXT NOT NULL, task TEXT,
    kind TEXT NOT NULL, nodes TEXT NOT NULL, status TEXT NOT NULL, message TEXT NOT NULL, created REAL NOT NULL,
    finished REAL, reached TEXT NOT NULL, hold_s REAL NOT NULL, rerouted INTEGER NOT NULL, method TEXT,
    PRIMARY KEY (mission_id, id));
CREATE TABLE IF NOT EXISTS uavs (
    mission_id TEXT NOT NULL REFERENCES missions(id), id TEXT NOT NULL, node TEXT NOT NULL, phase TEXT NOT NULL,
    active INTEGER NOT NULL, travelled REAL NOT NULL, assignment_id INTEGER, drop_reason TEXT NOT NULL,
    PRIMARY KEY (mission_id, id));
CREATE TABLE IF NOT EXISTS events (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, t REAL NOT NULL, kind TEXT NOT NULL, mission_id TEXT, uav_id TEXT,
    data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS events_mission ON events (mission_id, seq);
CREATE INDEX IF NOT EXISTS events_kind ON events (kind, seq);
CREATE TABLE IF NOT EXISTS telemetry (
    mission_id TEXT NOT NULL, uav_id TEXT NOT NULL, source TEXT NOT NULL, count INTEGER NOT NULL,
    first_t REAL, last_t REAL, last_position TEXT, min_battery REAL, max_speed REAL NOT NULL,
    distance REAL NOT NULL, PRIMARY KEY (mission_id, uav_id, source));
CREATE TABLE IF NOT EXISTS alert_acks (
    seq INTEGER PRIMARY KEY REFERENCES events(seq), t REAL NOT NULL, by TEXT NOT NULL, note TEXT NOT NULL);
"""


class SqliteStore(Store):
    """The embedded store: one SQLite file in WAL mode, written by its own thread.

    Args:
        path: database file (created with its folder if missing); ``":memory:"`` for tests.
        synchronous: SQLite ``synchronous`` pragma; ``NORMAL`` is durable across process
            crashes in WAL mode (only a power cut can lose the last commits); ``FULL`` also
            survives power loss at some write cost.

    Writes are queued to a :class:`~gcs.store_writer.BatchWriter` (see the module
    docstring); one process writes a database at a time (the event sequence numbers are
    given out in memory). :attr:`on_error` (``message -> None``) hears of writes that failed.
    """

    def __init__(self, path: str | Path, synchronous: str = "NORMAL") -> None:
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30.0)
        self._lock = threading.RLock()
        """Guards the open unit, the depth and the event counter (never held while SQLite works)."""
        self._db_lock = threading.RLock()
        """Guards the connection (the writer holds it while it commits; reads take it)."""
        self._depth = 0
        self._unit: list[Op] = []
        self._after_unit: list[tuple[Callable[[], None], Callable[[BaseException], None] | None]] = []
        """when_written callbacks made inside the open transaction: they wait for its unit too."""
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        self.journal_mode = str(mode).lower()
        if synchronous.upper() not in {"OFF", "NORMAL", "FULL", "EXTRA"}:
            raise ValueError(f"synchronous must be OFF, NORMAL, FULL or EXTRA, got {synchronous!r}")
        self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)
        row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is None:
            self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
        else:
            self._migrate(int(row[0]))
        last = self._db.execute(
            "SELECT MAX(n) FROM (SELECT MAX(seq) AS n FROM events UNION ALL "
            "SELECT seq FROM sqlite_sequence WHERE name='events')"
        ).fetchone()[0]
        self._seq = int(last or 0)
        self._writer = BatchWriter(self._db, self._db_lock, self._write_failed)
        self.on_error: Callable[[str], None] | None = None

    def _write_failed(self, message: str) -> None:
        if self.on_error is not None:
            self.on_error(message)

    def _migrate(self, version: int) -> None:
        """Bring a database of an older schema up to :data:`SCHEMA_VERSION` (newer ones are refused)."""
        if version > SCHEMA_VERSION or (version < SCHEMA_VERSION and version not in _MIGRATIONS):
            raise RuntimeError(f"database {self.path} has schema {version}, this code needs {SCHEMA_VERSION}")
        while version < SCHEMA_VERSION:
            self._db.execute("BEGIN")
            self._db.execute(_MIGRATIONS[version])
            version += 1
            self._db.execute("UPDATE meta SET value=? WHERE key='schema'", (str(version),))
            self._db.execute("COMMIT")

    def _exec(self, sql: str, args: tuple = ()) -> None:
        """Queue one write: into the open transaction's unit, else as a unit of its own."""
        with self._lock:
            if self._depth:
                self._unit.append((sql, args))
                return
            self._writer.submit([(sql, args)])

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """One unit (one atomic commit) for every write inside (nested calls join the outer one).

        The writes are kept even when the block raises: the in-memory mission has made
        those changes (a refusal can follow a legitimate update), and the file must match it.
        """
        with self._lock:
            self._depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                after: list[tuple[Callable[[], None], Callable[[BaseException], None] | None]] = []
                if self._depth == 0:
                    if self._unit:
                        unit, self._unit = self._unit, []
                        self._writer.submit(unit)
                    after, self._after_unit = self._after_unit, []
            for done, failed in after:
                self._writer.when_written(done, failed)

    def when_written(self, done: Callable[[], None], failed: Callable[[BaseException], None] | None = None) -> None:
        """Run ``done`` once every write made so far is committed (:meth:`BatchWriter.when_written`);
        inside a transaction, once the transaction's writes are too."""
        with self._lock:
            if self._depth:
                self._after_unit.append((done, failed))
                return
        self._writer.when_written(done, failed)

    async def written(self) -> None:
        """Wait until every write queued so far is committed (raises the error of a failed last write)."""
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def failed(exc: BaseException) -> None:
            if not fut.done():
                fut.set_exception(exc)

        self.when_written(lambda: None if fut.done() else fut.set_result(None), failed)
        await fut

    def pending(self) -> bool:
        return self._writer.pending()

    def flush(self) -> None:
        """Block until every write queued so far is committed."""
        self._writer.flush()

    @property
    def writer(self) -> BatchWriter:
        """The writer thread (its ``batches`` and ``units`` counters show the batching)."""
        return self._writer

    def _all(self, sql: str, args: tuple = ()) -> list[tuple]:
        """A read, after every write queued before it has committed (read-your-writes).

        The writes of a transaction still open are not queued yet, so a read inside one
        sees what was there before it (no caller reads its own writes inside one).
        """
        self._writer.flush()
        with self._db_lock:
            return self._db.execute(sql, args).fetchall()

    # scenarios
    def add_scenario(self, name: str, data: dict[str, Any], path: str | None = None) -> str:
        sid = scenario_hash(data)
        self._exec(
            "INSERT OR IGNORE INTO scenarios VALUES (?, ?, ?, ?, ?)", (sid, name, path, json.dumps(data), time.time())
        )
        return sid

    def scenario(self, scenario_id: str) -> dict[str, Any]:
        rows = self._all("SELECT data FROM scenarios WHERE id=?", (scenario_id,))
        if not rows:
            raise KeyError(scenario_id)
        return json.loads(rows[0][0])

    # missions
    def save_mission(self, record: MissionRecord) -> None:
        self._exec(
            "INSERT INTO missions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(id) DO UPDATE SET "
            "scenario_id=excluded.scenario_id, allocator=excluded.allocator, state=excluded.state, "
            "updated=excluded.updated",
            (
                record.id,
                record.scenario_id,
                record.name,
                record.kind,
                record.allocator,
                record.requested_allocator or record.allocator,
                str(record.state),
                record.created,
                record.updated,
            ),
        )

    @staticmethod
    def _mission(row: tuple) -> MissionRecord:
        mid, sid, name, kind, alloc, req, state, created, updated = row
        return MissionRecord(mid, sid, name, kind, alloc, MissionState(state), created, updated, req)

    def mission(self, mission_id: str) -> MissionRecord:
        rows = self._all("SELECT * FROM missions WHERE id=?", (mission_id,))
        if not rows:
            raise KeyError(mission_id)
        return self._mission(rows[0])

    def missions(self, states: tuple[MissionState, ...] | None = None) -> list[MissionRecord]:
        out = [self._mission(r) for r in self._all("SELECT * FROM missions ORDER BY created, id")]
        return [m for m in out if states is None or m.state in states]

    # tasks
    def save_task(self, mission_id: str, task: TaskRecord) -> None:
        self._exec(
            "INSERT OR REPLACE INTO tasks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                mission_id,
                task.id,
                task.order,
                task.node,
                task.kind,
                task.status,
                task.uav,
                task.assignment_id,
                int(task.sync),
                task.land_duration_s,
                task.landing_height,
                task.done_at,
            ),
        )

    def tasks(self, mission_id: str) -> list[TaskRecord]:
        rows = self._all("SELECT * FROM tasks WHERE mission_id=? ORDER BY ord", (mission_id,))
        return [
            TaskRecord(tid, node, kind, status, uav, aid, bool(sync), land, height, done, order)
            for _m, tid, order, node, kind, status, uav, aid, sync, land, height, done in rows
        ]

    # assignments
    def save_assignment(self, mission_id: str, record: AssignmentRecord) -> None:
        self._exec(
            "INSERT OR REPLACE INTO assignments VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                mission_id,
                record.id,
                record.uav,
                record.task,
                record.kind,
                json.dumps(record.nodes),
                record.status,
                record.message,
                record.created,
                record.finished,
                json.dumps(record.reached),
                record.hold_s,
                int(record.rerouted),
                record.method,
            ),
        )

    def assignments(self, mission_id: str, uav_id: str | None = None) -> list[AssignmentRecord]:
        rows = self._all("SELECT * FROM assignments WHERE mission_id=? ORDER BY id", (mission_id,))
        out = [
            AssignmentRecord(
                aid,
                uav,
                task,
                kind,
                json.loads(nodes),
                status,
                msg,
                created,
                fin,
                json.loads(reached),
                hold,
                bool(rr),
                method,
            )
            for _m, aid, uav, task, kind, nodes, status, msg, created, fin, reached, hold, rr, method in rows
        ]
        return [a for a in out if uav_id is None or a.uav == uav_id]

    # uavs
    def save_uav(self, mission_id: str, record: UavRecord) -> None:
        self._exec(
            "INSERT OR REPLACE INTO uavs VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (
                mission_id,
                record.id,
                record.node,
                record.phase,
                int(record.active),
                record.travelled,
                record.assignment_id,
                record.drop_reason,
            ),
        )

    def uavs(self, mission_id: str) -> list[UavRecord]:
        rows = self._all("SELECT * FROM uavs WHERE mission_id=? ORDER BY rowid", (mission_id,))
        return [
            UavRecord(uid, node, phase, bool(active), trav, aid, reason)
            for _m, uid, node, phase, active, trav, aid, reason in rows
        ]

    # events
    def add_event(self, event: Event) -> int:
        data = json.dumps(event.data, default=str)
        with self._lock:
            self._seq += 1
            event.seq = self._seq
            self._exec(
                "INSERT INTO events (seq, t, kind, mission_id, uav_id, data) VALUES (?, ?, ?, ?, ?, ?)",
                (event.seq, event.t, event.kind, event.mission_id, event.uav_id, data),
            )
        return event.seq

    def events(
        self,
        mission_id: str | None = None,
        since: int = 0,
        limit: int = 1000,
        kind: str | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        sql = "SELECT seq, t, kind, mission_id, uav_id, data FROM events WHERE seq > ?"
        args: list[Any] = [since]
        if kinds is not None:
            sql += f" AND kind IN ({', '.join('?' * len(kinds))})" if kinds else " AND 0"
            args.extend(kinds)
        if mission_id is not None:
            sql += " AND mission_id = ?"
            args.append(mission_id)
        if kind is not None:
            sql += " AND kind = ?"
            args.append(kind)
        sql += " ORDER BY seq LIMIT ?"
        args.append(limit)
        return [Event(t, k, m, u, json.loads(d), seq) for seq, t, k, m, u, d in self._all(sql, tuple(args))]

    # telemetry
    def save_telemetry(self, summary: TelemetrySummary) -> None:
        s = summary
        self._exec(
            "INSERT OR REPLACE INTO telemetry VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                s.mission_id or "",
                s.uav_id,
                s.source,
                s.count,
                s.first_t,
                s.last_t,
                json.dumps(s.last_position) if s.last_position is not None else None,
                s.min_battery,
                s.max_speed,
                s.distance,
            ),
        )

    def telemetry(self, mission_id: str | None = None) -> list[TelemetrySummary]:
        rows = self._all("SELECT * FROM telemetry ORDER BY mission_id, uav_id, source")
        out = []
        for mid, uid, src, count, t0, t1, pos, batt, vmax, dist in rows:
            if mission_id is not None and mid != mission_id:
                continue
            p = tuple(json.loads(pos)) if pos else None
            out.append(TelemetrySummary(uid, mid or None, count, t0, t1, p, batt, vmax, dist, src))  # type: ignore[arg-type]
        return out

    # alert acknowledgements
    def ack_alert(self, seq: int, t: float, by: str, note: str = "") -> None:
        self._exec("INSERT OR IGNORE INTO alert_acks VALUES (?, ?, ?, ?)", (seq, t, by, note))

    def alert_acks(self) -> dict[int, tuple[float, str, str]]:
        return {seq: (t, by, note) for seq, t, by, note in self._all("SELECT seq, t, by, note FROM alert_acks")}

    def close(self) -> None:
        """Commit what is queued (an open transaction's writes too), stop the writer, close the file."""
        with self._lock:
            if self._unit:
                unit, self._unit = self._unit, []
                self._writer.submit(unit)
        self._writer.close()
        with self._db_lock:
            self._db.close()

    def dump(self, mission_id: str) -> dict[str, Any]:
        """Everything stored about one mission, as JSON-ready data (for reports and debugging)."""
        return {
            "mission": asdict(self.mission(mission_id)),
            "tasks": [asdict(t) for t in self.tasks(mission_id)],
            "assignments": [asdict(a) for a in self.assignments(mission_id)],
            "uavs": [asdict(u) for u in self.uavs(mission_id)],
        }
