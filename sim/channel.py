"""The SITL vehicle's sensor channel: binary-framed arrays over loopback TCP.

A real companion computer reads its camera and LiDAR drivers; in simulation the SITL
vehicle (:mod:`sim.sitl.vehicle`) publishes the same data here and the onboard agent's
simulation adapter reads it with :class:`SensorSubscriber`. Bulk arrays travel as raw
little-endian bytes, never JSON.

Transport: the publisher listens on TCP (``127.0.0.1``, port 0 allowed; ``port`` reports
the bound one); any number of subscribers connect. A slow subscriber loses its oldest
queued messages rather than stalling the simulation.

Wire format of one message (all integers little-endian)::

    header  24 bytes  "<4sBBHIdI": magic b"CSAR", version (1), flags, topic length,
                      sequence number (u32), stamp (f64, vehicle time in seconds),
                      body length
    topic   ascii     e.g. "depth"
    body              u16 array count, then per array:
                          u8 name length, name (ascii),
                          u8 dtype code (see DTYPES), u8 ndim, ndim x u32 shape,
                          the C-order data (prod(shape) * itemsize bytes)
    crc     u32       zlib.crc32 of header + topic + body

Flags: bit 0 ``FLAG_TRUTH`` marks ground truth (for evaluation only; an onboard agent
must not read it). Topics the vehicle publishes each sensor tick, all with the tick's
sequence number and stamp, in this order: ``slam``, ``imu``, ``depth``, ``scan``,
``down``, optionally ``cloud``, ``truth``, then ``tick`` (no arrays) which closes the set;
:meth:`SensorSubscriber.read_bundle` returns one closed set. ``imu`` is also sent at the
IMU rate between ticks (carrying the next tick's sequence number); a bundle holds the last.

Arrays per topic (world frame ENU, body frame FLU, SI units):

=========  =================================================================================
``slam``   ``pose`` (4,) f8: LiDAR-SLAM x, y, z, yaw (z drifts)
``imu``    ``vz`` (1,) f8 vertical velocity (up); ``attitude`` (3,) f8 roll, pitch, yaw;
           ``t`` (1,) f8 sample time
``depth``  ``depth`` (H, W) f4 forward z-depth, m (``nan`` invalid, ``inf`` nothing in range)
``scan``   ``ranges`` (72,) f8 minimum range per 5-degree sector, m (``inf``: no return)
``down``   ``depth`` (h, w) f4 downward depth, m (``nan`` invalid)
``cloud``  ``points`` (K, 3) f4 3-D LiDAR returns in the body frame at the sensor
``truth``  ``pos``, ``vel``, ``attitude`` (3,) f8, ``yaw_rate`` (1,), ``est_pos`` (3,) (the
           autopilot's estimate), ``flags`` (4,) u1: landed, collided, armed, failsafe
=========  =================================================================================
"""

from __future__ import annotations

import contextlib
import queue
import socket
import struct
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

MAGIC = b"CSAR"
VERSION = 1
FLAG_TRUTH = 1
HEADER = struct.Struct("<4sBBHIdI")
MAX_BODY = 64 * 1024 * 1024
DTYPES: dict[int, np.dtype] = {
    1: np.dtype("<f4"),
    2: np.dtype("<f8"),
    3: np.dtype("u1"),
    4: np.dtype("<i4"),
    5: np.dtype("<i8"),
    6: np.dtype("<u2"),
    7: np.dtype("?"),
}
_CODES = {dt: code for code, dt in DTYPES.items()}

TICK = "tick"


class ChannelError(ValueError):
    """A malformed message (bad magic, version, lengths, dtype or checksum)."""


@dataclass(frozen=True)
class Message:
    """One decoded message."""

    topic: str
    seq: int
    stamp: float
    arrays: dict[str, NDArray]
    flags: int = 0

    @property
    def is_truth(self) -> bool:
        return bool(self.flags & FLAG_TRUTH)


def encode(topic: str, seq: int, stamp: float, arrays: dict[str, NDArray], flags: int = 0) -> bytes:
    """Serialise one message (see the module docstring for the layout).

    Raises:
        ChannelError: for an unsupported dtype, a non-ascii or too-long name.
    """
    t = topic.encode("ascii")
    parts = [struct.pack("<H", len(arrays))]
    for name, arr in arrays.items():
        a = np.asarray(arr)
        if not a.flags.c_contiguous:
            a = a.copy(order="C")
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        code = _CODES.get(np.dtype(dt))
        if code is None:
            raise ChannelError(f"array {name!r}: unsupported dtype {a.dtype}")
        nb = name.encode("ascii")
        if len(nb) > 255 or a.ndim > 255:
            raise ChannelError(f"array {name!r}: name or rank too long")
        parts.append(struct.pack("<B", len(nb)) + nb + struct.pack("<BB", code, a.ndim))
        parts.append(struct.pack(f"<{a.ndim}I", *a.shape))
        parts.append(a.astype(DTYPES[code], copy=False).tobytes())
    body = b"".join(parts)
    head = HEADER.pack(MAGIC, VERSION, flags, len(t), seq & 0xFFFFFFFF, stamp, len(body))
    crc = zlib.crc32(body, zlib.crc32(t, zlib.crc32(head)))
    return head + t + body + struct.pack("<I", crc)


def decode_body(topic: str, seq: int, stamp: float, flags: int, body: bytes) -> Message:
    """Parse a message body into arrays (which own their memory).

    Raises:
        ChannelError: on any inconsistency.
    """
    mv = memoryview(body)
    try:
        (n,) = struct.unpack_from("<H", mv, 0)
        off = 2
        arrays: dict[str, NDArray] = {}
        for _ in range(n):
            ln = mv[off]
            off += 1
            name = bytes(mv[off : off + ln]).decode("ascii")
            off += ln
            code, ndim = mv[off], mv[off + 1]
            off += 2
            if code not in DTYPES:
                raise ChannelError(f"array {name!r}: unknown dtype code {code}")
            shape = struct.unpack_from(f"<{ndim}I", mv, off)
            off += 4 * ndim
            dt = DTYPES[code]
            size = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            if off + size > len(mv):
                raise ChannelError(f"array {name!r}: data runs past the body")
            arrays[name] = np.frombuffer(mv[off : off + size], dtype=dt).reshape(shape).copy()
            off += size
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise ChannelError(f"malformed body of topic {topic!r}: {exc}") from None
    if off != len(mv):
        raise ChannelError(f"topic {topic!r}: {len(mv) - off} trailing bytes in body")
    return Message(topic, seq, stamp, arrays, flags)


class FrameReader:
    """Incremental parser: feed bytes, get whole messages."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Message]:
        self._buf += data
        out: list[Message] = []
        while len(self._buf) >= HEADER.size:
            magic, ver, flags, tlen, seq, stamp, blen = HEADER.unpack_from(self._buf, 0)
            if magic != MAGIC:
                raise ChannelError(f"bad magic {bytes(magic)!r}")
            if ver != VERSION:
                raise ChannelError(f"unsupported channel version {ver}")
            if blen > MAX_BODY:
                raise ChannelError(f"body of {blen} bytes exceeds {MAX_BODY}")
            total = HEADER.size + tlen + blen + 4
            if len(self._buf) < total:
                break
            t0 = HEADER.size
            topic_b = bytes(self._buf[t0 : t0 + tlen])
            body = bytes(self._buf[t0 + tlen : t0 + tlen + blen])
            (crc,) = struct.unpack_from("<I", self._buf, t0 + tlen + blen)
            head = bytes(self._buf[:t0])
            del self._buf[:total]
            if zlib.crc32(body, zlib.crc32(topic_b, zlib.crc32(head))) != crc:
                raise ChannelError("checksum mismatch")
            out.append(decode_body(topic_b.decode("ascii", "replace"), seq, stamp, flags, body))
        return out


class _Client:
    def __init__(self, sock: socket.socket, max_queue: int) -> None:
        self.sock = sock
        self.q: deque[bytes] = deque(maxlen=max_queue)
        self.cv = threading.Condition()
        self.alive = True
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def push(self, data: bytes) -> None:
        with self.cv:
            if len(self.q) == self.q.maxlen:
                self.dropped += 1
            self.q.append(data)
            self.cv.notify()

    def _run(self) -> None:
        try:
            while self.alive:
                with self.cv:
                    while not self.q and self.alive:
                        self.cv.wait(0.5)
                    if not self.alive:
                        break
                    data = self.q.popleft()
                self.sock.sendall(data)
        except OSError:
            pass
        finally:
            self.alive = False
            with contextlib.suppress(OSError):
                self.sock.close()

    def close(self) -> None:
        with self.cv:
            self.alive = False
            self.cv.notify()


class SensorPublisher:
    """Serves messages to every connected subscriber.

    Args:
        host: address to bind (loopback by default).
        port: TCP port; 0 lets the OS choose (read :attr:`port`).
        max_queue: per-subscriber backlog in messages before the oldest are dropped.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, max_queue: int = 64) -> None:
        self._srv = socket.create_server((host, port))
        self._srv.settimeout(0.2)
        self.host, self.port = self._srv.getsockname()[:2]
        self._max_queue = max_queue
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._running = True
        self._accepter = threading.Thread(target=self._accept, daemon=True)
        self._accepter.start()

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def subscribers(self) -> int:
        with self._lock:
            self._clients = [c for c in self._clients if c.alive]
            return len(self._clients)

    def _accept(self) -> None:
        while self._running:
            try:
                sock, _ = self._srv.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(_Client(sock, self._max_queue))

    def publish(self, topic: str, seq: int, stamp: float, arrays: dict[str, NDArray], truth: bool = False) -> int:
        """Send one message to all subscribers; returns its size in bytes."""
        data = encode(topic, seq, stamp, arrays, FLAG_TRUTH if truth else 0)
        with self._lock:
            clients = [c for c in self._clients if c.alive]
            self._clients = clients
        for c in clients:
            c.push(data)
        return len(data)

    def end_tick(self, seq: int, stamp: float) -> None:
        """Close the set of messages of sensor tick ``seq``."""
        self.publish(TICK, seq, stamp, {})

    def close(self) -> None:
        self._running = False
        with contextlib.suppress(OSError):
            self._srv.close()
        with self._lock:
            for c in self._clients:
                c.close()
            self._clients = []


@dataclass
class SensorBundle:
    """All messages of one sensor tick, keyed by topic."""

    seq: int
    stamp: float
    messages: dict[str, Message] = field(default_factory=dict)

    def array(self, topic: str, name: str) -> NDArray | None:
        m = self.messages.get(topic)
        return None if m is None else m.arrays.get(name)


class SensorSubscriber:
    """Connects to a :class:`SensorPublisher` and receives its messages on a thread.

    Args:
        address: ``"host:port"`` of the publisher.
        connect_timeout_s: how long to retry connecting (the vehicle may still be starting).
        max_queue: messages kept unread before the oldest are dropped.

    Raises:
        ConnectionError: when no publisher answers within ``connect_timeout_s``.
    """

    def __init__(self, address: str, connect_timeout_s: float = 5.0, max_queue: int = 256) -> None:
        host, _, port_s = address.rpartition(":")
        if not host or not port_s.isdigit():
            raise ValueError(f"sensor channel address must be host:port, got {address!r}")
        deadline = time.monotonic() + connect_timeout_s
        last: OSError | None = None
        while True:
            try:
                self._sock = socket.create_connection((host, int(port_s)), timeout=1.0)
                break
            except OSError as exc:
                last = exc
                if time.monotonic() > deadline:
                    raise ConnectionError(f"no sensor publisher at {address}: {last}") from None
                time.sleep(0.05)
        self._sock.settimeout(0.5)
        self._q: queue.Queue[Message] = queue.Queue(maxsize=max_queue)
        # several seconds of ticks: a reader that fell behind still gets every IMU sample
        self._bundles: queue.Queue[SensorBundle] = queue.Queue(maxsize=64)
        self._pending: dict[int, SensorBundle] = {}
        self._running = True
        self.error: Exception | None = None
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        return self._running and self._thread.is_alive()

    def _put(self, q: queue.Queue, item: object) -> None:
        while True:
            try:
                q.put_nowait(item)
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    q.get_nowait()
                    self.dropped += 1

    def _run(self) -> None:
        reader = FrameReader()
        try:
            while self._running:
                try:
                    data = self._sock.recv(1 << 20)
                except TimeoutError:
                    continue
                if not data:
                    break
                for m in reader.feed(data):
                    self._route(m)
        except (OSError, ChannelError) as exc:
            if self._running:
                self.error = exc
        finally:
            self._running = False
            with contextlib.suppress(OSError):
                self._sock.close()

    def _route(self, m: Message) -> None:
        if m.topic == TICK:
            b = self._pending.pop(m.seq, None) or SensorBundle(m.seq, m.stamp)
            self._put(self._bundles, b)
            for s in [s for s in self._pending if s < m.seq]:
                del self._pending[s]
            return
        self._put(self._q, m)
        b = self._pending.setdefault(m.seq, SensorBundle(m.seq, m.stamp))
        b.messages[m.topic] = m

    def recv(self, timeout_s: float = 1.0) -> Message | None:
        """The next message of any topic (``None`` after ``timeout_s``)."""
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def read_bundle(self, timeout_s: float = 1.0, latest: bool = True) -> SensorBundle | None:
        """The next complete tick (with ``latest``, skip to the newest one already waiting)."""
        try:
            b = self._bundles.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if latest:
            while True:
                try:
                    b = self._bundles.get_nowait()
                except queue.Empty:
                    break
        return b

    def read_bundles(self, timeout_s: float = 1.0) -> list[SensorBundle]:
        """Every complete tick waiting, oldest first (waits up to ``timeout_s`` for the first one).

        For a reader that fell behind and still needs what it skipped: the IMU samples of
        the ticks between two frames it processes (:class:`agents.sensors.SimSensorSource`
        integrates them). Empty when nothing came in time.
        """
        try:
            out = [self._bundles.get(timeout=timeout_s)]
        except queue.Empty:
            return []
        while True:
            try:
                out.append(self._bundles.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._running = False
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._thread.join(timeout=2.0)
