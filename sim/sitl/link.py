"""MAVLink 2 over UDP for the SITL vehicle, built on pymavlink's generated codec.

Addresses (``--mavlink``):

* ``udpin:HOST:PORT`` (or bare ``HOST:PORT``): listen there (port 0: the OS chooses) and
  talk to every peer that has sent us a packet in the last ``peer_timeout_s``; this is what
  ``mavutil.mavlink_connection("udpout:HOST:PORT")``, MAVProxy ``--master=udpout:...`` and
  MAVSDK ``udpout://`` connect to.
* ``udpout:HOST:PORT``: also send to that fixed address from the start (as PX4 SITL sends
  to a GCS on 14550), listening on an OS-chosen local port for its replies.

Every frame sent is MAVLink 2. Frames from peers may be MAVLink 1 or 2.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

MAV = mavlink2


@dataclass(frozen=True)
class LinkAddress:
    """A parsed ``--mavlink`` address."""

    mode: str
    host: str
    port: int

    @classmethod
    def parse(cls, text: str) -> LinkAddress:
        """Parse ``udpin:H:P``, ``udpout:H:P`` or ``H:P``.

        Raises:
            ValueError: naming what is wrong.
        """
        mode = "udpin"
        rest = text.strip()
        for m in ("udpin:", "udpout:", "udp:"):
            if rest.startswith(m):
                mode = "udpout" if m == "udpout:" else "udpin"
                rest = rest[len(m) :]
                break
        host, _, port_s = rest.rpartition(":")
        if not host or not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
            raise ValueError(f"MAVLink address must be udpin:HOST:PORT, udpout:HOST:PORT or HOST:PORT, got {text!r}")
        if mode == "udpout" and int(port_s) == 0:
            raise ValueError(f"udpout needs a destination port, got {text!r}")
        return cls(mode, host, int(port_s))


class _Fanout:
    """File-like sink for pymavlink's ``MAVLink.send``: one datagram to each live peer."""

    def __init__(self, sock: socket.socket, link: MavlinkLink) -> None:
        self.sock = sock
        self.link = link

    def write(self, buf: bytes) -> None:
        for peer in self.link.peers():
            with contextlib.suppress(OSError):
                self.sock.sendto(buf, peer)


class MavlinkLink:
    """A UDP MAVLink endpoint with pymavlink's codec.

    Args:
        address: where to listen / send (see the module docstring).
        sysid: our MAVLink system id; compid: our component id (1 = autopilot).
        peer_timeout_s: forget a peer silent this long.

    Attributes:
        mav: the pymavlink codec; ``link.mav.heartbeat_send(...)`` sends to every peer.
    """

    def __init__(self, address: str, sysid: int, compid: int = 1, peer_timeout_s: float = 30.0) -> None:
        self.address = LinkAddress.parse(address)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind = (self.address.host, self.address.port) if self.address.mode == "udpin" else ("127.0.0.1", 0)
        if self.address.mode == "udpout" and self.address.host not in ("127.0.0.1", "localhost"):
            bind = ("0.0.0.0", 0)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]
        self.fixed_peer = (self.address.host, self.address.port) if self.address.mode == "udpout" else None
        self._peers: dict[tuple[str, int], float] = {}
        self.peer_timeout_s = peer_timeout_s
        self.mav = MAV.MAVLink(_Fanout(self.sock, self), srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.bad_frames = 0
        self.sysid = sysid

    def peers(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        self._peers = {p: t for p, t in self._peers.items() if now - t <= self.peer_timeout_s}
        out = list(self._peers)
        if self.fixed_peer is not None and self.fixed_peer not in self._peers:
            out.append(self.fixed_peer)
        return out

    def poll(self, timeout_s: float) -> list:
        """Receive every waiting datagram (waiting up to ``timeout_s`` for the first)."""
        msgs: list = []
        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        if not r:
            return msgs
        while True:
            try:
                data, peer = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self._peers[peer] = time.monotonic()
            try:
                parsed = self.mav.parse_buffer(data) or []
            except MAV.MAVError:
                self.bad_frames += 1
                parsed = []
            finally:
                self._reset_parser()
            for m in parsed:
                if m.get_type() == "BAD_DATA":
                    self.bad_frames += 1
                else:
                    msgs.append(m)
        return msgs

    def _reset_parser(self) -> None:
        """Drop any partial frame: a UDP datagram carries whole frames, so a truncated or
        garbage tail must not swallow the start of the next datagram."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = MAV.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
