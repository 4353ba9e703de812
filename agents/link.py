"""The onboard agent's link to the ground station: one websocket speaking :mod:`coopsar.protocol`.

The link must survive what a Wi-Fi link in a building does: drop out, come back, stall.

* It reconnects by itself with exponential backoff (with jitter) and says hello again; the
  server's ``welcome`` tells the agent where the mission stands.
* Control messages (task requests, reached reports, ready, action done) are queued and sent
  in order once connected; telemetry is latest-only (a stale pose has no value).
* Every LiDAR scan is kept until the server acknowledges its ``seq`` and re-sent after a
  reconnect or when its ack is overdue, so no map data is lost to an outage. The server
  de-duplicates by ``seq``, so a re-send is harmless.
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
    PROTOCOL_VERSION,
    Error,
    Hello,
    ProtocolError,
    ScanAck,
    ScanFrame,
    Telemetry,
    Welcome,
    encode,
    encode_scan,
    parse_server_message,
)

log = logging.getLogger(__name__)

#: Hello refusals that retrying cannot cure: the link stops and reports them.
FATAL_CODES = frozenset({"bad_token", "bad_version", "unknown_uav", "not_hello"})


def default_seq_start() -> int:
    """A scan sequence start that keeps increasing across agent restarts.

    The server forgets sequence numbers far below the highest it has seen, so a restarted
    agent must not start again at 0. Twenty counts per second of wall clock since 2023 stay
    below 2^32 until about 2029 and outrun any scan rate the agent uses (a few Hz).
    """
    return int((time.time() - 1.67e9) * 20.0) % (2**32 - 2**24)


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
            scans are dropped (and counted) rather than exhausting the companion's memory.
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
    messages_sent: int = 0
    messages_received: int = 0
    errors: list[str] = field(default_factory=list)


@dataclass
class _PendingScan:
    data: bytes
    sent_at: float | None = None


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
        self._kick()

    def send_telemetry(self, message: Telemetry) -> None:
        """Replace the telemetry to send next (latest only; dropped while offline)."""
        with self._lock:
            self._telemetry = message
        self._kick()

    def send_scan(self, points: ArrayLike, pose: tuple[float, float, float, float], stamp: float) -> int:
        """Buffer a body-frame point cloud for sending until acknowledged. Returns its ``seq``.

        Raises:
            ProtocolError: when the points do not fit a scan frame (shape or count).
        """
        pts = np.asarray(points, dtype=np.float32)
        with self._lock:
            seq = self._seq
            data = encode_scan(ScanFrame(self.config.uav_id, seq, float(stamp), tuple(map(float, pose)), pts))
            self._seq = (self._seq + 1) % 2**32
            self._pending[seq] = _PendingScan(data)
            self._pending_bytes += len(data)
            self.stats.scans_queued += 1
            while self._pending_bytes > self.config.max_buffer_bytes and len(self._pending) > 1:
                _, old = self._pending.popitem(last=False)
                self._pending_bytes -= len(old.data)
                self.stats.scans_dropped += 1
        self._kick()
        return seq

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
            if isinstance(msg, Error):
                self.stats.errors.append(f"{msg.code}: {msg.message}")
                log.warning("server error: %s: %s", msg.code, msg.message)
            with self._lock:
                self._inbox.append(msg)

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
