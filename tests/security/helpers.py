"""Attack tools for the security tests: raw MAVLink senders, a websocket that never reads, RSS.

Everything here talks to real sockets: UDP datagrams a spoofer would send, a TCP websocket
client written by hand (so that it can stop reading, which library clients never do), and
the kernel's own account of a server process's memory.
"""

from __future__ import annotations

import base64
import os
import socket
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from coopsar import mavsign


class _Out:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, data: bytes) -> None:
        self.buf += data


class MavSender:
    """One MAVLink identity (system, component) on its own UDP socket, signed or not.

    Args:
        dest: where to send (the ground station or the vehicle).
        sysid, compid: the identity claimed.
        key: sign with this key (possibly the wrong one); None: unsigned.
        timestamp: force the first signing timestamp (10 us units since 2015).
    """

    def __init__(
        self,
        dest: tuple[str, int],
        sysid: int = 1,
        compid: int = 1,
        key: bytes | None = None,
        timestamp: int | None = None,
    ) -> None:
        self.dest = dest
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.out = _Out()
        self.tx = mavlink.MAVLink(self.out, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            mavsign.install(self.tx, key)
            if timestamp is not None:
                self.tx.signing.timestamp = timestamp
        self.sent: list[bytes] = []

    def frame(self, msg: object) -> bytes:
        self.out.buf = b""
        self.tx.send(msg)
        return self.out.buf

    def send(self, msg: object) -> bytes:
        data = self.frame(msg)
        self.sent.append(data)
        self.sock.sendto(data, self.dest)
        return data

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def heartbeat(self, custom_mode: int = 0, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> bytes:
        return self.send(self.tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, 129, custom_mode, 4))

    def receive(self, timeout: float = 2.0) -> list[object]:
        """Messages in the next datagram (empty on timeout)."""
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        return [m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def receive_raw(self, timeout: float = 2.0) -> bytes | None:
        self.sock.settimeout(timeout)
        try:
            return self.sock.recvfrom(65535)[0]
        except TimeoutError:
            return None

    def close(self) -> None:
        self.sock.close()


def wait_for(pred, timeout: float = 5.0, step: float = 0.02) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` passes (a bound on waiting, not a speed claim)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def rss_mb(pid: int) -> float:
    """Resident set size of a process, MiB, from ``/proc/PID/status`` (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def settled_rss_mb(pid: int, timeout: float = 60.0) -> float:
    """RSS once start-up work is over (the server preloads open3d in a thread after it
    starts): two readings a second apart within 1 MiB, so growth measured later is the test's."""
    end = time.monotonic() + timeout
    last = rss_mb(pid)
    while time.monotonic() < end:
        time.sleep(1.0)
        now = rss_mb(pid)
        if abs(now - last) < 1.0:
            return now
        last = now
    return last


class RawWebSocket:
    """A websocket client over a plain TCP socket that sends but never reads after the handshake.

    Library clients read incoming frames in the background; this one leaves them in the
    kernel buffers (kept small with ``SO_RCVBUF``), as a stuck or hostile UAV would.
    """

    def __init__(self, host: str, port: int, path: str = "/ws/uav", rcvbuf: int = 4096) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.connect((host, port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"handshake refused: {head[:80]!r}")

    def read_text(self) -> str:
        """Read one unfragmented server text frame (used only before the flood)."""
        _b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._exact(8))[0]
        return self._exact(n).decode()

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("closed")
            buf += chunk
        return buf

    def send_text(self, text: str) -> None:
        self.sock.sendall(ws_frame(text.encode(), opcode=1))

    def close(self) -> None:
        self.sock.close()


def ws_frame(payload: bytes, opcode: int = 1) -> bytes:
    """One masked client frame."""
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        head = struct.pack(">BB", 0x80 | opcode, 0x80 | n)
    elif n < 65536:
        head = struct.pack(">BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        head = struct.pack(">BBQ", 0x80 | opcode, 0x80 | 127, n)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return head + mask + masked
