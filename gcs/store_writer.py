"""The store's writer thread: SQLite writes leave the event loop, batched one commit per batch.

Why: a commit in WAL mode costs a ``write`` (and, at ``synchronous=FULL``, an ``fsync``),
and a checkpoint runs inside whichever commit crosses the WAL's size limit; on the event
loop each of those stalls every drone link. :class:`BatchWriter` takes *units* (the writes
of one handled message, applied atomically) from any thread, and a single thread commits
whatever units have queued up as one transaction.

Durability contract (what :class:`gcs.store.SqliteStore` and the server build on):

* a unit gets a *ticket* (1, 2, 3...) when it is submitted; the tickets commit in order;
* :meth:`BatchWriter.when_written` runs a callback on the event loop once every unit
  submitted so far is committed, so an acknowledgement (an assignment to a UAV, an HTTP
  answer to an operator) that is sent from such a callback is never sent for a write that a
  crash could still lose; callbacks run in the order they were registered, so replies to
  one link keep their order;
* :meth:`BatchWriter.flush` blocks until everything submitted so far is committed (the
  store's reads call it: read-your-writes);
* a unit that fails (a constraint, a full disk) is rolled back alone: the batch is retried
  unit by unit, the failed unit's callbacks are not run (its acknowledgement never goes
  out; their ``on_fail`` runs instead) and ``on_error`` tells the operator.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import operator
import sqlite3
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

Op = tuple[str, tuple]
"""One SQL statement and its arguments."""

MAX_BATCH_UNITS = 500
"""At most this many units per commit (a larger backlog commits in several batches)."""

IDLE_WAKE_S = 0.05
"""The writer looks at its queue at least this often, even when nobody woke it."""


@dataclass
class _Unit:
    ticket: int
    ops: list[Op]


@dataclass
class _Waiter:
    ticket: int
    done: Callable[[], None]
    failed: Callable[[BaseException], None] | None = None


@dataclass
class _Outcome:
    """What one batch did: the last ticket committed (or failed) and the failures by ticket."""

    upto: int
    failed: dict[int, BaseException] = field(default_factory=dict)


class BatchWriter:
    """Commits units of SQL statements on one thread (see the module docstring).

    Args:
        db: the connection to write with (``check_same_thread=False``, autocommit mode).
        db_lock: the lock every user of ``db`` holds (the store's reads share the connection).
        on_error: called with a message when a unit could not be stored (on the event loop
            when there is one, else on the writer thread).
    """

    def __init__(
        self, db: sqlite3.Connection, db_lock: threading.RLock, on_error: Callable[[str], None] | None = None
    ) -> None:
        self._db = db
        self._db_lock = db_lock
        self.on_error = on_error
        self._cv = threading.Condition()
        self._queue: deque[_Unit] = deque()
        self._submitted = 0
        self._committed = 0
        self._closing = False
        self._loop: asyncio.AbstractEventLoop | None = None
        # loop side (touched only on the event loop's thread)
        self._acked = 0
        self._waiters: deque[_Waiter] = deque()
        self._wake_pending = False  # a :meth:`_wake` is scheduled on the loop
        self.batches = 0
        self.units = 0
        self._thread = threading.Thread(target=self._run, name="store-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ submitting
    def submit(self, ops: list[Op]) -> int:
        """Queue one unit (applied atomically); returns its ticket.

        On the event loop the writer is woken once per loop step, after every unit that
        step submits (:meth:`_wake`): waking it hands it the GIL, and at 50 UAVs, one
        wake-up per handled message took 7 % of the loop's time in that hand-over alone.
        """
        with self._cv:
            if self._closing:
                raise RuntimeError("the store is closed")
            self._submitted += 1
            ticket = self._submitted
            self._queue.append(_Unit(ticket, ops))
            if self._wake_pending:
                return ticket
            loop = _running_loop()
            if loop is None:
                self._cv.notify()
                return ticket
            self._wake_pending = True
        loop.call_soon(self._wake)
        return ticket

    def _wake(self) -> None:
        with self._cv:
            self._wake_pending = False
            self._cv.notify()

    def pending(self) -> bool:
        """Whether a unit submitted so far is not yet committed and acknowledged on the loop."""
        return self._submitted > self._acked or bool(self._waiters)

    def flush(self, timeout: float | None = 30.0) -> None:
        """Block until every unit submitted so far is committed (or failed).

        Raises:
            TimeoutError: the writer did not get there within ``timeout`` seconds.
        """
        with self._cv:
            target = self._submitted
            self._cv.notify()  # a wake-up still due on the loop (see :meth:`submit`)
            if not self._cv.wait_for(lambda: self._committed >= target, timeout):
                raise TimeoutError(f"store writer did not commit ticket {target} within {timeout} s")

    # ------------------------------------------------------------------ waiting on the loop
    def when_written(self, done: Callable[[], None], failed: Callable[[BaseException], None] | None = None) -> None:
        """Run ``done`` once every unit submitted so far is committed (``failed`` instead
        when the last of them failed).

        On the event loop: at once when nothing is pending, else from the loop once the
        writer got there, in registration order. Without a running loop (a tool, a
        synchronous test): after a blocking :meth:`flush`.
        """
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            self.flush()
            done()
            return
        self._loop = loop
        ticket = self._submitted
        if ticket <= self._acked and not self._waiters:
            done()
            return
        self._waiters.append(_Waiter(ticket, done, failed))
        with self._cv:
            committed = self._committed
        if committed >= ticket:  # the writer got there before the waiter was queued
            self._release(_Outcome(committed))

    def _release(self, outcome: _Outcome) -> None:
        """Loop side: run the waiters whose tickets are done."""
        self._acked = max(self._acked, outcome.upto)
        while self._waiters and self._waiters[0].ticket <= self._acked:
            w = self._waiters.popleft()
            exc = outcome.failed.get(w.ticket)
            try:
                if exc is None:
                    w.done()
                elif w.failed is not None:
                    w.failed(exc)
            except Exception:
                log.exception("a store write callback failed")

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait(IDLE_WAKE_S)
                if not self._queue:
                    return
                batch = [self._queue.popleft() for _ in range(min(len(self._queue), MAX_BATCH_UNITS))]
            outcome = self._commit(batch)
            with self._cv:
                self._committed = outcome.upto
                self._cv.notify_all()
            self._report(outcome)

    def _commit(self, batch: list[_Unit]) -> _Outcome:
        outcome = _Outcome(batch[-1].ticket)
        with self._db_lock:
            try:
                self._apply(batch)
            except sqlite3.Error:
                # one bad unit must not take the others with it: again, one unit per commit
                for unit in batch:
                    try:
                        self._apply([unit])
                    except sqlite3.Error as exc:
                        outcome.failed[unit.ticket] = exc
        self.batches += 1
        self.units += len(batch)
        return outcome

    def _apply(self, units: list[_Unit]) -> None:
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            # runs of one statement (events, mostly) in one executemany: the thread holds
            # the GIL between statements, and the event loop needs it
            ops = (op for unit in units for op in unit.ops)
            for sql, run in itertools.groupby(ops, key=operator.itemgetter(0)):
                db.executemany(sql, [args for _sql, args in run])
            db.execute("COMMIT")
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                db.execute("ROLLBACK")
            raise

    def _report(self, outcome: _Outcome) -> None:
        for ticket, exc in outcome.failed.items():
            log.error("store write %d lost: %s", ticket, exc)
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(self._release, outcome)
                if outcome.failed and self.on_error is not None:
                    loop.call_soon_threadsafe(self.on_error, _message(outcome))
                return
        if outcome.failed and self.on_error is not None:
            self.on_error(_message(outcome))

    def close(self) -> None:
        """Commit what is queued, then stop the thread."""
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._thread.join()


def _running_loop() -> asyncio.AbstractEventLoop | None:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None


def _message(outcome: _Outcome) -> str:
    first = next(iter(outcome.failed.values()))
    return f"{len(outcome.failed)} store write(s) not saved: {type(first).__name__}: {first}"


__all__ = ["MAX_BATCH_UNITS", "BatchWriter", "Op"]
