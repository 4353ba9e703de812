"""The onboard agent's link to the ground station: one websocket speaking :mod:`coopsar.protocol`.

The link must survive what a Wi-Fi link in a building does: drop out, come back, stall.

* It reconnects by itself with exponential backoff (with jitter) and says hello again; the
  server's ``welcome`` tells the agent where the mission stands.
* Control messages (task requests, reached reports, ready, action done) are queued and sent
  in order once connected; telemetry is latest-only (a stale pose has no value).
* Every LiDAR scan is kept until the server acknowledges its ``seq`` (the server acks only
  once the scan is durably stored) and re-sent after a reconnect or when its ack is
  overdue, so no map data is lost to an outage. The server de-duplicates by (mission, UAV,
  ``seq``), also across its own restarts, so a re-send is harmless.
* A scan the server refuses (an ``error`` with ``ref="scan"`` and its ``seq``) is not re-sent
  forever: a refusal of the frame itself drops it, counted in ``stats.scans_refused`` and
  logged; a server-side failure (:data:`~coopsar.protocol.SCAN_RETRY_CODES`) keeps it for a
  later re-send; a ``seq_conflict`` (its number already used by a different scan) re-numbers
  it, at most :data:`MAX_RENUMBER` times.
* The buffers are bounded (``max_buffer_bytes`` of scans, ``max_outbox`` control messages).
  An overflow drops the oldest, counts it, and the counts go to the server in a
  :class:`~coopsar.protocol.LinkReport` after every (re)connect and whenever they grow, so
  the operator gets a warning event: a loss is never silent.
* Server messages are handed to the agent in arrival order (:meth:`GcsLink.poll`), so
  commands are obeyed in the order they were given.

The websocket runs on an asyncio loop in a background thread; the methods here are
thread-safe and never block the caller's control loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np
import websockets
from numpy.typing import ArrayLike
from pydantic import BaseModel

from coopsar.protocol import (
    MAX_SCAN_SEQ,
    PROTOCOL_VERSION,
    SCAN_RETRY_CODES,
    SENSOR_LIDAR,
    Error,
    Hello,
    LinkReport,
    ProtocolError,
    ScanAck,
    ScanFrame,
    Telemetry,
    Welcome,
    decode_scan,
    encode,
    encode_scan,
    parse_server_message,
)

log = logging.getLogger(__name__)

#: Hello refusals that retrying cannot cure: the link stops and reports them.
FATAL_CODES = frozenset({"bad_token", "bad_version", "unknown_uav", "not_hello"})

MAX_RENUMBER = 3
"""How often one scan is given a fresh seq after ``seq_conflict`` refusals before it is dropped."""


def default_seq_start() -> int:
    """A scan sequence start that keeps increasing across agent restarts: microseconds since 1970.

    The server keeps every (mission, UAV, seq) it stored, across its own restarts, so a
    restarted agent must not reuse numbers: one count per microsecond of wall clock
    outruns any scan rate (a few Hz) and stays below 2^63 for some 290,000 years. A clock
    set back far enough to reuse a number is caught by the server (``seq_conflict``: same
    seq, different scan) and the scan re-numbered, not lost.
    """
    return time.time_ns() // 1000


@dataclass(frozen=True)
class LinkConfig:
    """Where the ground station is and how hard to try to stay connected.

    Attributes:
        url: the server's UAV websocket, e.g. ``ws://127.0.0.1:8000/ws/uav``.
        uav_id: this UAV's id in the scenario.
        token: this UAV's link token (from the server settings).
        agent: software name sent in the hello, for the server's logs.
        backoff_initial_s: first reconnect delay; doubles per failure up to ``backoff_max_s``.
        backoff_max_s: the longest reconnect delay.
        open_timeout_s: connect + hello/welcome handshake limit.
        ping_interval_s: websocket keep-alive ping period (detects a stalled link).
        ping_timeout_s: a ping unanswered this long drops the connection.
        scan_resend_s: re-send a scan whose ack is this overdue.
        scan_window: most scans sent but not yet acknowledged at a time.
        max_buffer_bytes: bound on buffered, unacknowledged scan bytes; past it the oldest
            scans are dropped (counted and reported to the server) rather than exhausting
            the companion's memory.
        max_outbox: bound on queued control messages; past it the oldest are dropped
            (counted and reported to the server).
        seq_start: first scan sequence number (default :func:`default_seq_start`).
    """

    url: str
    uav_id: str
    token: str = ""
    agent: str = "coopsar-agent"
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 5.0
    open_timeout_s: float = 5.0
    ping_interval_s: float = 3.0
    ping_timeout_s: float = 10.0
    scan_resend_s: float = 3.0
    scan_window: int = 16
    max_buffer_bytes: int = 256 * 1024 * 1024
    max_outbox: int = 10_000
    seq_start: int | None = None


@dataclass
class LinkStats:
    """Counters a test or a report reads."""

    connects: int = 0
    disconnects: int = 0
    scans_queued: int = 0
    scans_sent: int = 0
    scans_acked: int = 0
    scans_dropped: int = 0
    scans_refused: int = 0
    scans_renumbered: int = 0
    scans_retried: int = 0
    dropped_seqs: tuple[int, int] | None = None
    messages_dropped: int = 0
    reports_sent: int = 0
    messages_sent: int = 0
    messages_received: int = 0
    errors: list[str] = field(default_factory=list)


@dataclass
class _PendingScan:
    data: bytes
    sent_at: float | None = None
    renumbered: int = 0


class LinkRefused(RuntimeError):
    """The server refused our hello for a reason retrying cannot fix (token, version, id)."""


class GcsLink:
    """A self-reconnecting websocket client for one UAV. Call :meth:`start`, then use it.

    Args:
        config: server address, identity and retry settings.
    """

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.stats = LinkStats()
        self._lock = threading.Lock()
        self._outbox: deque[BaseModel] = deque()
        self._telemetry: Telemetry | None = None
        self._pending: OrderedDict[int, _PendingScan] = OrderedDict()
        self._pending_bytes = 0
        self._inbox: deque[BaseModel] = deque()
        self._seq = default_seq_start() if config.seq_start is None else config.seq_start
        self._connected = threading.Event()
        self._stopped = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._last_rx = 0.0
        self._started = time.time()
        self._reported: tuple[int, int, int] | None = None
        self.refused: LinkRefused | None = None
        self.welcome: Welcome | None = None

    # ------------------------------------------------------------------ public API
    def start(self) -> GcsLink:
        """Start the background connection (returns at once; see :meth:`wait_connected`)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"gcs-link-{self.config.uav_id}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Close the connection and stop reconnecting."""
        self._stopped.set()
        self._kick()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> GcsLink:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        """True between a ``welcome`` and the next disconnect."""
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        return self._connected.wait(timeout_s)

    def silence_s(self) -> float:
        """Seconds since anything arrived from the server (``inf`` before the first welcome)."""
        return time.monotonic() - self._last_rx if self._last_rx else float("inf")

    def send(self, message: BaseModel) -> None:
        """Queue a control message; sent in order, once connected (kept across outages)."""
        if isinstance(message, Telemetry):
            self.send_telemetry(message)
            return
        with self._lock:
            self._outbox.append(message)
            while len(self._outbox) > self.config.max_outbox:
                lost = self._outbox.popleft()
                self.stats.messages_dropped += 1
                log.warning("link outbox full (%d): dropped a queued %s", self.config.max_outbox, lost.type)
        self._kick()

    def send_telemetry(self, message: Telemetry) -> None:
        """Replace the telemetry to send next (latest only; dropped while offline)."""
        with self._lock:
            self._telemetry = message
        self._kick()

    def send_scan(
        self, points: ArrayLike, pose: tuple[float, float, float, float], stamp: float, sensor: int = SENSOR_LIDAR
    ) -> int:
        """Buffer a body-frame point cloud for sending until acknowledged. Returns its ``seq``.

        ``sensor`` marks the frame (:data:`~coopsar.protocol.SENSOR_LIDAR` sweeps, or
        :data:`~coopsar.protocol.SENSOR_DEPTH` camera points): both share this link's one
        ``seq`` space, buffer and acknowledgement, so nothing acknowledged is lost either way.

        Raises:
            ProtocolError: when the points do not fit a scan frame (shape or count), or
                ``seq_exhausted`` past :data:`~coopsar.protocol.MAX_SCAN_SEQ` (never wraps).
        """
        pts = np.asarray(points, dtype=np.float32)
        with self._lock:
            seq = self._next_seq()
            data = encode_scan(ScanFrame(self.config.uav_id, seq, float(stamp), tuple(map(float, pose)), pts, sensor))
            self._seq = seq + 1
            self._pending[seq] = _PendingScan(data)
            self._pending_bytes += len(data)
            self.stats.scans_queued += 1
            self._trim_buffer()
        self._kick()
        return seq

    def _next_seq(self) -> int:
        if self._seq > MAX_SCAN_SEQ:
            raise ProtocolError("seq_exhausted", f"scan seq would pass 2^63-1 ({MAX_SCAN_SEQ}); it never wraps")
        return self._seq

    def _trim_buffer(self) -> None:
        """Drop the oldest scans past ``max_buffer_bytes`` (caller holds the lock); counted, reported."""
        while self._pending_bytes > self.config.max_buffer_bytes and len(self._pending) > 1:
            seq, old = self._pending.popitem(last=False)
            self._pending_bytes -= len(old.data)
            self.stats.scans_dropped += 1
            lo, hi = self.stats.dropped_seqs or (seq, seq)
            self.stats.dropped_seqs = (min(lo, seq), max(hi, seq))
            log.warning("scan buffer over %d bytes: dropped scan %d unsent", self.config.max_buffer_bytes, seq)

    @property
    def pending_scans(self) -> int:
        """Scans buffered and not yet acknowledged."""
        with self._lock:
            return len(self._pending)

    @property
    def queued_messages(self) -> int:
        with self._lock:
            return len(self._outbox)

    def poll(self) -> list[BaseModel]:
        """Server messages received since the last call, oldest first (acks excluded)."""
        with self._lock:
            out = list(self._inbox)
            self._inbox.clear()
        return out

    # ------------------------------------------------------------------ background
    def _kick(self) -> None:
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(wake.set)

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        backoff = self.config.backoff_initial_s
        while not self._stopped.is_set():
            try:
                await self._session()
                backoff = self.config.backoff_initial_s
            except LinkRefused as exc:
                self.refused = exc
                self.stats.errors.append(str(exc))
                log.error("link to %s refused: %s", self.config.url, exc)
                return
            except (OSError, TimeoutError, websockets.exceptions.WebSocketException, ProtocolError) as exc:
                if self._connected.is_set():
                    backoff = self.config.backoff_initial_s
                log.info("link to %s down (%s); retrying in %.1f s", self.config.url, exc, backoff)
            finally:
                if self._connected.is_set():
                    self.stats.disconnects += 1
                self._connected.clear()
            if self._stopped.is_set():
                return
            delay = backoff * random.uniform(0.8, 1.2)
            backoff = min(backoff * 2.0, self.config.backoff_max_s)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopped_wait(), timeout=delay)

    async def _stopped_wait(self) -> None:
        while not self._stopped.is_set():
            await asyncio.sleep(0.05)

    async def _session(self) -> None:
        cfg = self.config
        async with websockets.connect(
            cfg.url,
            open_timeout=cfg.open_timeout_s,
            ping_interval=cfg.ping_interval_s,
            ping_timeout=cfg.ping_timeout_s,
            max_size=None,
            close_timeout=1.0,
        ) as ws:
            await ws.send(encode(Hello(uav_id=cfg.uav_id, token=cfg.token, version=PROTOCOL_VERSION, agent=cfg.agent)))
            first = await asyncio.wait_for(ws.recv(), timeout=cfg.open_timeout_s)
            reply = parse_server_message(first)
            if isinstance(reply, Error):
                if reply.code in FATAL_CODES:
                    raise LinkRefused(f"{reply.code}: {reply.message}")
                raise ProtocolError(reply.code, reply.message)
            if not isinstance(reply, Welcome):
                raise ProtocolError("unexpected", f"expected welcome, got {reply.type!r}")
            self._last_rx = time.monotonic()
            with self._lock:
                self.welcome = reply
                self._inbox.append(reply)
                for p in self._pending.values():
                    p.sent_at = None
                self._reported = None  # report the loss counters again on this connection
            self.stats.connects += 1
            self._connected.set()
            reader = asyncio.create_task(self._reader(ws))
            writer = asyncio.create_task(self._writer(ws))
            done, pending = await asyncio.wait({reader, writer}, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()
            for t in pending:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            for t in done:
                exc = t.exception()
                if exc is not None:
                    raise exc

    async def _reader(self, ws: websockets.ClientConnection) -> None:
        async for raw in ws:
            self._last_rx = time.monotonic()
            if isinstance(raw, bytes):
                continue
            try:
                msg = parse_server_message(raw)
            except ProtocolError as exc:
                self.stats.errors.append(f"bad server frame: {exc}")
                continue
            self.stats.messages_received += 1
            if isinstance(msg, ScanAck):
                with self._lock:
                    p = self._pending.pop(msg.seq, None)
                    if p is not None:
                        self._pending_bytes -= len(p.data)
                        self.stats.scans_acked += 1
                self._kick()
                continue
            if isinstance(msg, Error) and msg.ref == "scan" and msg.seq is not None:
                self._scan_refused(msg)
                self._kick()
                continue
            if isinstance(msg, Error):
                self.stats.errors.append(f"{msg.code}: {msg.message}")
                log.warning("server error: %s: %s", msg.code, msg.message)
            with self._lock:
                self._inbox.append(msg)

    def _scan_refused(self, err: Error) -> None:
        """Handle a refusal naming a scan: retry later, re-number, or drop it (counted, logged)."""
        assert err.seq is not None
        self.stats.errors.append(f"scan {err.seq}: {err.code}: {err.message}")
        with self._lock:
            p = self._pending.get(err.seq)
            if p is None:
                return
            if err.code in SCAN_RETRY_CODES:
                p.sent_at = time.monotonic()  # re-sent once scan_resend_s has passed
                self.stats.scans_retried += 1
                log.warning("server could not store scan %d (%s); will re-send", err.seq, err.message)
                return
            del self._pending[err.seq]
            self._pending_bytes -= len(p.data)
            if err.code == "seq_conflict" and p.renumbered < MAX_RENUMBER:
                try:
                    self._renumber(p)
                    return
                except ProtocolError as exc:
                    log.error("scan %d cannot be re-numbered: %s", err.seq, exc)
            self.stats.scans_refused += 1
        log.warning("server refused scan %d: %s: %s (dropped, not re-sent)", err.seq, err.code, err.message)

    def _renumber(self, p: _PendingScan) -> None:
        """Give a scan the next free seq (caller holds the lock)."""
        f = decode_scan(p.data, max_bytes=len(p.data))
        seq = self._next_seq()
        self._seq = seq + 1
        data = encode_scan(ScanFrame(f.uav_id, seq, f.stamp, f.pose, f.points, f.sensor))
        self._pending[seq] = _PendingScan(data, renumbered=p.renumbered + 1)
        self._pending_bytes += len(data)
        self.stats.scans_renumbered += 1
        log.warning("scan %d re-numbered %d after a seq conflict", f.seq, seq)

    def _due_report(self) -> LinkReport | None:
        """A :class:`LinkReport` when the loss counters changed since the last one on this link."""
        with self._lock:
            counts = (self.stats.scans_dropped, self.stats.scans_refused, self.stats.messages_dropped)
            if counts == self._reported or not any(counts):
                return None
            self._reported = counts
            return LinkReport(
                agent_started=self._started,
                scans_dropped=counts[0],
                scans_refused=counts[1],
                messages_dropped=counts[2],
                dropped_seqs=self.stats.dropped_seqs,
            )

    async def _writer(self, ws: websockets.ClientConnection) -> None:
        assert self._wake is not None
        while not self._stopped.is_set():
            self._wake.clear()
            while True:
                with self._lock:
                    msg = self._outbox[0] if self._outbox else None
                if msg is None:
                    break
                await ws.send(encode(msg))
                with self._lock:
                    if self._outbox and self._outbox[0] is msg:
                        self._outbox.popleft()
                self.stats.messages_sent += 1
            report = self._due_report()
            if report is not None:
                await ws.send(encode(report))
                self.stats.reports_sent += 1
            with self._lock:
                tel, self._telemetry = self._telemetry, None
            if tel is not None:
                await ws.send(encode(tel))
                self.stats.messages_sent += 1
            for seq, data in self._due_scans():
                await ws.send(data)
                with self._lock:
                    if seq in self._pending:
                        self._pending[seq].sent_at = time.monotonic()
                self.stats.scans_sent += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), timeout=0.25)
        await ws.close()

    def _due_scans(self) -> list[tuple[int, bytes]]:
        now = time.monotonic()
        out: list[tuple[int, bytes]] = []
        with self._lock:
            in_flight = sum(
                1
                for p in self._pending.values()
                if p.sent_at is not None and now - p.sent_at < self.config.scan_resend_s
            )
            room = self.config.scan_window - in_flight
            for seq, p in self._pending.items():
                if room <= 0:
                    break
                if p.sent_at is None or now - p.sent_at >= self.config.scan_resend_s:
                    out.append((seq, p.data))
                    room -= 1
        return out
