"""MAVLink 2 over UDP for the SITL vehicle, built on pymavlink's generated codec.

Addresses (``--mavlink``):

* ``udpin:HOST:PORT`` (or bare ``HOST:PORT``): listen there (port 0: the OS chooses) and
  talk to every peer that has sent us a packet in the last ``peer_timeout_s``; this is what
  ``mavutil.mavlink_connection("udpout:HOST:PORT")``, MAVProxy ``--master=udpout:...`` and
  MAVSDK ``udpout://`` connect to.
* ``udpout:HOST:PORT``: also send to that fixed address from the start (as PX4 SITL sends
  to a GCS on 14550), listening on an OS-chosen local port for its replies.

Every frame sent is MAVLink 2. Frames from peers may be MAVLink 1 or 2.

Signing (``key``, see :mod:`coopsar.mavsign`): every frame sent is signed, and a received
frame counts only if its signature verifies (unsigned ones too with ``allow_unsigned``;
a bad signature never). Without a key the link is unsigned, as standard clients (MAVSDK,
QGroundControl, MAVProxy) expect. Only a datagram with an accepted frame makes its sender a
peer, so a stranger's garbage or forgeries get no telemetry back.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from coopsar import mavsign

MAV = mavlink2
log = logging.getLogger(__name__)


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
        key: 32-byte MAVLink 2 signing key, or None for an unsigned link.
        allow_unsigned: with a key, still accept frames that carry no signature.

    Attributes:
        mav: the pymavlink codec; ``link.mav.heartbeat_send(...)`` sends to every peer.
        bad_frames: frames dropped (bad CRC, garbage, refused signature).
        rejections: dropped frames by reason.
    """

    def __init__(
        self,
        address: str,
        sysid: int,
        compid: int = 1,
        peer_timeout_s: float = 30.0,
        key: bytes | None = None,
        allow_unsigned: bool = False,
    ) -> None:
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
        self.verifier = mavsign.install(self.mav, key, allow_unsigned) if key is not None else None
        self.signed = key is not None
        self.bad_frames = 0
        self.rejections: dict[str, int] = {}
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
            if self.verifier is not None:
                self.verifier.begin_frame()
            try:
                parsed = self.mav.parse_buffer(data) or []
            except MAV.MAVError as exc:
                self._drop(str(exc))
                parsed = []
            finally:
                self._reset_parser()
            accepted = False
            for m in parsed:
                if m.get_type() == "BAD_DATA":
                    reason = str(m.reason)
                    if reason == "Invalid signature" and self.verifier and self.verifier.last_rejection:
                        reason = self.verifier.last_rejection.reason
                    self._drop(reason)
                else:
                    msgs.append(m)
                    accepted = True
            if accepted:
                self._peers[peer] = time.monotonic()
        return msgs

    def _drop(self, reason: str) -> None:
        self.bad_frames += 1
        kind = reason[:24]
        self.rejections[kind] = self.rejections.get(kind, 0) + 1
        if self.rejections[kind] == 1:
            log.warning("MAVLink frame dropped: %s (further ones of this kind are counted)", reason)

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
