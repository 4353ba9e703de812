"""The planner worker: the anytime search (:mod:`gcs.allocation.anytime`) in its own process.

Planning must not run on the server's event loop (the exact search took 1.4 to 26 s there
under load, and every drone link waited). :class:`Planner` owns one worker process,
started with the ``spawn`` method so that it shares no locks or threads with the server; the
worker loads the GAT once, warms it up, and answers requests one at a time. A request
carries a :class:`~gcs.allocation.anytime.PlanProblem` and a deadline; the worker sends the
GAT's first decision and then every better plan as it finds it, and ``done`` when it stops.

The caller waits until the deadline plus :attr:`Planner.grace_s` and keeps the best plan
received. :class:`PlanOutcome` says how it ended:

- ``complete``: the worker finished within the deadline;
- ``deadline``: the deadline came first; the best plan by then is returned and the worker
  stops at its next check (each stage checks the deadline);
- ``overrun``: nothing complete came in time (a stage ran long or the worker is busy);
  whatever arrived is returned, and a worker still busy at the next request is replaced;
- ``died``: the worker process ended (it is restarted at the next request);
- ``not_ready``: the worker is still starting (loading torch and the weights).

``fallback`` is True whenever no complete plan came back: the caller keeps its last plan
and should raise an event with ``reason``. :meth:`Planner.plan_sync` blocks the calling
thread only (it waits on a pipe, the CPU work is in the worker);
``await planner.plan(...)`` waits in a thread and never blocks the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import multiprocessing as mp
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Literal

import numpy as np

from gcs.allocation.anytime import PlanProblem, PlanResult

log = logging.getLogger(__name__)

Status = Literal["complete", "deadline", "overrun", "died", "not_ready"]

WORKER_NICE = 10
"""Niceness of the worker process: planning yields the CPU to the server's event loop."""


@dataclass(frozen=True)
class PlanRequest:
    """One request to the worker.

    Attributes:
        id: request number (answers to stale requests are dropped).
        problem: the problem.
        deadline_s: budget, counted from the worker's receipt.
        stall_s: the worker sleeps this long before starting (simulates an overloaded
            worker; used by the tests of the overrun fallback).
    """

    id: int
    problem: PlanProblem
    deadline_s: float
    stall_s: float = 0.0


@dataclass
class PlanOutcome:
    """What :meth:`Planner.plan_sync` got back.

    Attributes:
        plan: the best complete plan received (None when none came).
        first: the GAT's first decision, when it came.
        status: see the module docstring.
        reason: why no complete plan came, for an operator event (None when one did).
        waited_s: how long the caller waited.
    """

    plan: PlanResult | None
    first: PlanResult | None
    status: Status
    reason: str | None
    waited_s: float

    @property
    def fallback(self) -> bool:
        """True when the caller must fall back to its last plan (no complete plan came)."""
        return self.plan is None


def _worker_main(conn: Connection, weights: str | None, use_gat: bool, nice: int = 0) -> None:
    """Worker process: load the GAT, warm up, then answer requests until ``None`` or EOF."""
    import os

    from coopsar.threads import use_threads
    from gcs.allocation import anytime, ruin_recreate

    if nice > 0:
        with contextlib.suppress(OSError, AttributeError):  # not every platform has nice
            os.nice(nice)
    use_threads(1, numba=False)
    gat, error = None, None
    if use_gat:
        try:
            from gcs.allocation.gat_allocator import GATAllocator

            gat = GATAllocator.load(weights)
        except Exception as exc:  # reported to the caller, which runs without the learned stages
            error = f"{type(exc).__name__}: {exc}"
    warm = PlanProblem(np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]]), 1, np.zeros(1), np.ones(1, bool))
    anytime.search(warm, 0.5, lambda _r: None, gat)
    ruin_recreate.warm_up()
    conn.send(("ready", 0, {"gat": gat is not None, "error": error}))
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return
        if req.stall_s > 0:
            time.sleep(req.stall_s)
        try:
            anytime.search(req.problem, req.deadline_s, lambda r, rid=req.id: conn.send(("plan", rid, r)), gat)
            conn.send(("done", req.id, None))
        except Exception as exc:
            conn.send(("error", req.id, f"{type(exc).__name__}: {exc}"))


class Planner:
    """Client of one planner worker process (see the module docstring).

    Args:
        weights: GAT weights file (default: the shipped one).
        use_gat: load the GAT in the worker (False: classical and exact stages only).
        grace_s: how long past the deadline the caller still waits for the worker's answer.
        busy_wait_s: how long a new request waits for a worker still finishing an abandoned
            one (every stage checks its deadline, so it ends soon) before replacing it.
        nice: scheduling niceness added to the worker (:data:`WORKER_NICE` by default): on
            a busy machine the server's drone links, which wait on the CPU for every frame,
            go before the planning, which only loses search time before its deadline.
    """

    def __init__(
        self,
        weights: str | None = None,
        use_gat: bool = True,
        grace_s: float = 0.25,
        busy_wait_s: float = 2.0,
        nice: int | None = None,
    ) -> None:
        self.weights, self.use_gat, self.grace_s, self.busy_wait_s = weights, use_gat, grace_s, busy_wait_s
        self.nice = WORKER_NICE if nice is None else int(nice)
        self._proc: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._ready = False
        self._busy: int | None = None  # request the worker has not reported done
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self.gat_loaded: bool | None = None
        self.worker_error: str | None = None

    # -- process management ------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        """The worker's process id (None when not running)."""
        return self._proc.pid if self._proc is not None and self._proc.is_alive() else None

    def start(self, wait_s: float | None = None) -> bool:
        """Start the worker if it is not running; wait up to ``wait_s`` for it to be ready.

        Returns:
            True when the worker is ready.
        """
        with self._lock:
            self._ensure()
            return self._wait_ready(wait_s or 0.0)

    def _ensure(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        self._drop()
        ctx = mp.get_context("spawn")
        ours, theirs = ctx.Pipe(duplex=True)
        proc = ctx.Process(
            target=_worker_main,
            args=(theirs, self.weights, self.use_gat, self.nice),
            name="coopsar-planner",
            daemon=True,
        )
        proc.start()
        theirs.close()
        self._proc, self._conn, self._ready, self._busy = proc, ours, False, None

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join(timeout=5)
        self._proc, self._conn, self._ready, self._busy = None, None, False, None

    def _wait_ready(self, wait_s: float) -> bool:
        end = time.monotonic() + wait_s
        while not self._ready:
            msg = self._recv(max(0.0, end - time.monotonic()))
            if msg is None:
                return False
            self._handle_stale(msg)
        return True

    def _recv(self, timeout: float) -> tuple | None:
        """One message, or None on timeout. Raises EOFError when the worker is gone."""
        assert self._conn is not None
        if not self._conn.poll(timeout):
            if self._proc is not None and not self._proc.is_alive():
                raise EOFError("planner worker exited")
            return None
        return self._conn.recv()

    def _handle_stale(self, msg: tuple) -> None:
        kind, rid, body = msg
        if kind == "ready":
            self._ready, self.gat_loaded, self.worker_error = True, body["gat"], body["error"]
            if body["error"]:
                log.warning("planner worker runs without the GAT: %s", body["error"])
        elif kind in ("done", "error") and rid == self._busy:
            self._busy = None

    def close(self) -> None:
        """Stop the worker (politely, then by force)."""
        with self._lock:
            if self._conn is not None and self._proc is not None and self._proc.is_alive():
                try:
                    self._conn.send(None)
                    self._proc.join(timeout=2)
                except (OSError, BrokenPipeError):
                    pass
            self._drop()

    # -- planning ------------------------------------------------------------------------

    def plan_sync(self, problem: PlanProblem, deadline_s: float, stall_s: float = 0.0) -> PlanOutcome:
        """Ask for a plan and wait until the deadline (plus grace) at most; see :class:`PlanOutcome`.

        Raises:
            ValueError: a non-positive deadline.
        """
        if not deadline_s > 0:
            raise ValueError(f"deadline_s must be positive, got {deadline_s}")
        with self._lock:
            return self._plan(problem, deadline_s, stall_s)

    async def plan(self, problem: PlanProblem, deadline_s: float, stall_s: float = 0.0) -> PlanOutcome:
        """:meth:`plan_sync` from a thread: the event loop keeps running while the worker plans."""
        return await asyncio.to_thread(self.plan_sync, problem, deadline_s, stall_s)

    def _plan(self, problem: PlanProblem, deadline_s: float, stall_s: float) -> PlanOutcome:
        t0 = time.monotonic()
        end = t0 + deadline_s + self.grace_s

        def out(status: Status, reason: str | None, plan=None, first=None) -> PlanOutcome:
            return PlanOutcome(plan, first, status, reason, time.monotonic() - t0)

        try:
            self._ensure()
            self._drain()
            if self._busy is not None:
                self._wait_done(self.busy_wait_s)
            if self._busy is not None:
                log.warning("planner worker still busy with request %s; replacing it", self._busy)
                self._drop()
                self._ensure()
            if not self._wait_ready(max(0.0, end - time.monotonic())):
                return out("not_ready", "planner worker is still starting (loading the GAT)")
            rid = next(self._ids)
            assert self._conn is not None
            self._conn.send(PlanRequest(rid, problem, deadline_s, stall_s))
            self._busy = rid
        except (EOFError, OSError, BrokenPipeError) as exc:
            self._drop()
            return out("died", f"planner worker died before the request: {exc}")
        best: PlanResult | None = None
        first: PlanResult | None = None
        while True:
            try:
                msg = self._recv(max(0.0, end - time.monotonic()))
            except (EOFError, OSError) as exc:
                self._drop()
                reason = None if best is not None else f"planner worker died while planning: {exc}"
                return out("died", reason, best, first)
            if msg is None:
                if best is not None:
                    return out("deadline", None, best, first)
                return out("overrun", f"no plan within {deadline_s:g} s (+{self.grace_s:g} s grace)", None, first)
            kind, got, body = msg
            if got != rid:
                self._handle_stale(msg)
                continue
            if kind == "plan":
                if body.complete:
                    best = body
                else:
                    first = body
            elif kind == "done":
                self._busy = None
                return out("complete", None, best, first)
            elif kind == "error":
                self._busy = None
                return out("complete" if best else "died", None if best else f"planner failed: {body}", best, first)

    def _wait_done(self, wait_s: float) -> None:
        """Give a worker still finishing an abandoned request up to ``wait_s`` to report done."""
        end = time.monotonic() + wait_s
        while self._busy is not None:
            msg = self._recv(max(0.0, end - time.monotonic()))
            if msg is None:
                return
            self._handle_stale(msg)

    def _drain(self) -> None:
        """Read every message already waiting (answers to requests the caller gave up on)."""
        while self._conn is not None:
            msg = self._recv(0.0)
            if msg is None:
                return
            self._handle_stale(msg)


def probe_problem(n_uavs: int, n_tasks: int, seed: int = 0) -> PlanProblem:
    """A random ``n_uavs x n_tasks`` problem (points in a 20 m box, straight-line metres).

    Cheap to build (one distance matrix), so a load probe can ask the worker for a plan of a
    given size without doing graph work on the caller's thread (``coopsar bench server
    --plan-every``).

    Raises:
        ValueError: a non-positive size.
    """
    if n_uavs < 1 or n_tasks < 1:
        raise ValueError(f"a probe problem needs at least one UAV and one task, got {n_uavs}x{n_tasks}")
    pts = np.random.default_rng(seed).uniform(0.0, 20.0, size=(n_uavs + n_tasks, 3))
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    return PlanProblem(dist, n_uavs, np.zeros(n_uavs), np.ones(n_uavs, bool))


_SHARED: Planner | None = None
_SHARED_LOCK = threading.Lock()


def shared_planner() -> Planner:
    """The process-wide planner (one worker for every mission of a server), started on first use."""
    global _SHARED
    with _SHARED_LOCK:
        if _SHARED is None:
            _SHARED = Planner()
        return _SHARED
