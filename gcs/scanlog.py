"""Durable LiDAR scans: append-only segment files, indexed in the server's SQLite database.

The server acknowledges a scan (``scan_ack``) only once :meth:`ScanLog.append` has returned,
so an acknowledged scan survives a crash of the server process, and the live clouds of a
mission can be rebuilt from disk after a restart (:meth:`ScanLog.replay`).

Layout: each (mission, UAV) has one segment file ``<data_dir>/scans/<mission>/<uav>.seg``
holding the scan frames exactly as they arrived on the wire (:func:`coopsar.protocol.encode_scan`
format, self-describing), back to back. The table ``scan_index`` in the server's database
has one row per stored scan: ``(mission_id, uav_id, seq)`` as the primary key (the
de-duplication key), the segment offset and length, a CRC-32 of the frame and its point
count, and the server clock when it was stored (``received``, nullable: rows written before
the column existed have none), which places the scan on the mission's timeline in a
recording (:mod:`gcs.recording`), since the frame's own ``stamp`` is the UAV's clock.

Why segment files and not blobs in SQLite: a mission sends megabytes of points a second,
and blobs would grow the database (and every WAL checkpoint, which runs inside whichever
connection commits, the mission's included) by that much, slowing the mission writes that
share the file. A segment append is one sequential ``write``; the index row is a few dozen
bytes. Order of the two writes: frame first, then the index row in its own transaction, so
an index row always points at a complete frame; a crash between them leaves unindexed
bytes at the end of a segment, which are ignored (the scan was not acknowledged, so the
agent sends it again and it is appended again). Durability matches the store's
``synchronous`` setting: ``NORMAL`` survives a process crash (the OS holds both writes);
``FULL``/``EXTRA`` also ``fsync`` the segment before committing the index row, to survive
power loss.

De-duplication: a frame whose (mission, UAV, seq) is already indexed is a re-send when its
CRC matches (reported as a duplicate, not stored again), and a sequence-number collision
when it does not (:class:`SeqConflict`: a different scan under a used number, e.g. an agent
restarted with its clock set back), which is refused rather than silently merged or lost.

Thread safety: one lock serialises appends; the index uses its own SQLite connection
(``busy_timeout``), so appends can run in a worker thread beside the mission's writes.
"""

from __future__ import annotations

import logging
import os
import re
import sqlite3
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from coopsar.protocol import ProtocolError, ScanFrame, decode_scan

log = logging.getLogger(__name__)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS scan_index (
    mission_id TEXT NOT NULL, uav_id TEXT NOT NULL, seq INTEGER NOT NULL, segment TEXT NOT NULL,
    offset INTEGER NOT NULL, length INTEGER NOT NULL, crc INTEGER NOT NULL, points INTEGER NOT NULL,
    received REAL, PRIMARY KEY (mission_id, uav_id, seq)) WITHOUT ROWID;
"""

_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


class SeqConflict(ValueError):
    """A scan arrived under a sequence number already used by a different scan."""


@dataclass(frozen=True)
class Appended:
    """Outcome of :meth:`ScanLog.append`: ``duplicate`` when an identical frame was stored before."""

    duplicate: bool


@dataclass(frozen=True)
class ReplayStats:
    """What a :meth:`ScanLog.replay` read: scans returned and index rows that could not be read."""

    scans: int
    unreadable: int


def _file_name(ident: str) -> str:
    """A safe file name for a mission or UAV id (ids that are not get a hex form)."""
    if _SAFE.match(ident) and ".." not in ident:
        return ident
    return "x-" + ident.encode().hex()[:200]


class ScanLog:
    """Durable scan storage (see the module docstring).

    Args:
        db_path: the server's SQLite database file (the index table is created in it).
        data_dir: the server's data directory (segments go under ``scans/``).
        synchronous: ``OFF``, ``NORMAL``, ``FULL`` or ``EXTRA``, as :class:`gcs.store.SqliteStore`.
    """

    def __init__(self, db_path: str | Path, data_dir: str | Path, synchronous: str = "NORMAL") -> None:
        level = synchronous.upper()
        if level not in {"OFF", "NORMAL", "FULL", "EXTRA"}:
            raise ValueError(f"synchronous must be OFF, NORMAL, FULL or EXTRA, got {synchronous!r}")
        self.root = Path(data_dir) / "scans"
        self.fsync = level in {"FULL", "EXTRA"}
        path = str(db_path)
        if path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=10.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(f"PRAGMA synchronous={level}")
        self._db.executescript(_SCHEMA)
        columns = {r[1] for r in self._db.execute("PRAGMA table_info(scan_index)")}
        if "received" not in columns:  # an index written before the column existed
            self._db.execute("ALTER TABLE scan_index ADD COLUMN received REAL")
        self._lock = threading.Lock()
        self._files: dict[Path, BinaryIO] = {}

    def _segment(self, mission_id: str, uav_id: str) -> Path:
        return Path(_file_name(mission_id)) / f"{_file_name(uav_id)}.seg"

    def _open(self, rel: Path) -> BinaryIO:
        f = self._files.get(rel)
        if f is None:
            path = self.root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            f = self._files[rel] = open(path, "ab")  # noqa: SIM115 - kept open for appends, closed in close()
        return f

    def append(self, mission_id: str, frame: ScanFrame, data: bytes, received: float | None = None) -> Appended:
        """Store one validated scan frame durably under ``mission_id``.

        Args:
            mission_id: the mission the scan belongs to (``"unassigned"`` between missions).
            frame: the decoded frame (gives the UAV, seq and point count).
            data: the frame's bytes exactly as received (what is stored and replayed).
            received: the server clock at arrival (kept in the index for recordings).

        Returns:
            ``Appended(duplicate=True)`` for an identical re-send of a stored scan.

        Raises:
            SeqConflict: a different scan is already stored under this (mission, UAV, seq).
            OSError, sqlite3.Error: the disk refused; nothing was acknowledged.
        """
        crc = zlib.crc32(data)
        with self._lock:
            row = self._db.execute(
                "SELECT crc, length FROM scan_index WHERE mission_id=? AND uav_id=? AND seq=?",
                (mission_id, frame.uav_id, frame.seq),
            ).fetchone()
            if row is not None:
                if (row[0], row[1]) == (crc, len(data)):
                    return Appended(duplicate=True)
                raise SeqConflict(
                    f"seq {frame.seq} of {frame.uav_id} in mission {mission_id} is already used by a different scan"
                )
            rel = self._segment(mission_id, frame.uav_id)
            f = self._open(rel)
            offset = f.seek(0, os.SEEK_END)
            f.write(data)
            f.flush()
            if self.fsync:
                os.fsync(f.fileno())
            self._db.execute(
                "INSERT INTO scan_index VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    mission_id,
                    frame.uav_id,
                    frame.seq,
                    rel.as_posix(),
                    offset,
                    len(data),
                    crc,
                    len(frame.points),
                    received,
                ),
            )
        return Appended(duplicate=False)

    def missions(self) -> list[str]:
        """Missions with stored scans."""
        with self._lock:
            return [r[0] for r in self._db.execute("SELECT DISTINCT mission_id FROM scan_index ORDER BY mission_id")]

    def count(self, mission_id: str, uav_id: str | None = None) -> int:
        """Stored scans of a mission (of one UAV)."""
        sql, args = "SELECT COUNT(*) FROM scan_index WHERE mission_id=?", [mission_id]
        if uav_id is not None:
            sql += " AND uav_id=?"
            args.append(uav_id)
        with self._lock:
            return int(self._db.execute(sql, args).fetchone()[0])

    def uavs(self, mission_id: str) -> list[str]:
        """UAVs with stored scans in a mission."""
        with self._lock:
            sql = "SELECT DISTINCT uav_id FROM scan_index WHERE mission_id=? ORDER BY uav_id"
            return [r[0] for r in self._db.execute(sql, (mission_id,))]

    def replay(self, mission_id: str, stats: list[ReplayStats] | None = None) -> Iterator[ScanFrame]:
        """The stored scans of a mission, per UAV in seq order, decoded from their segments.

        A row whose bytes are missing or fail the CRC or decoding (a disk fault) is skipped
        and logged; ``stats`` (when given) gets the counts appended at the end.
        """
        for frame, _received in self.replay_timed(mission_id, stats):
            yield frame

    def replay_timed(
        self, mission_id: str, stats: list[ReplayStats] | None = None, uav_id: str | None = None
    ) -> Iterator[tuple[ScanFrame, float | None]]:
        """As :meth:`replay` (of one UAV when ``uav_id`` is given), each scan with its ``received`` time."""
        sql = "SELECT uav_id, seq, segment, offset, length, crc, received FROM scan_index WHERE mission_id=?"
        args: list[object] = [mission_id]
        if uav_id is not None:
            sql += " AND uav_id=?"
            args.append(uav_id)
        with self._lock:
            for f in self._files.values():
                f.flush()
            rows = self._db.execute(sql + " ORDER BY uav_id, seq", args).fetchall()
        good = bad = 0
        handles: dict[str, BinaryIO] = {}
        try:
            for uav, seq, segment, offset, length, crc, received in rows:
                frame = self._read(handles, segment, offset, length, crc)
                if frame is None or frame.uav_id != uav or frame.seq != seq:
                    bad += 1
                    log.error("scan %s/%s seq %s unreadable in %s at %d", mission_id, uav, seq, segment, offset)
                    continue
                good += 1
                yield frame, received
        finally:
            for h in handles.values():
                h.close()
            if stats is not None:
                stats.append(ReplayStats(good, bad))

    def _read(self, handles: dict[str, BinaryIO], segment: str, offset: int, length: int, crc: int) -> ScanFrame | None:
        h = handles.get(segment)
        if h is None:
            try:
                h = handles[segment] = open(self.root / segment, "rb")  # noqa: SIM115 - closed by replay
            except OSError:
                return None
        h.seek(offset)
        data = h.read(length)
        if len(data) != length or zlib.crc32(data) != crc:
            return None
        try:
            return decode_scan(data, max_bytes=len(data))
        except ProtocolError:
            return None

    def close(self) -> None:
        """Close the segment files and the index connection."""
        with self._lock:
            for f in self._files.values():
                f.close()
            self._files.clear()
            self._db.close()
