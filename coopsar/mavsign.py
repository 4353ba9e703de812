"""MAVLink 2 message signing shared by the ground station, the SITL vehicle and the agent.

Every coopsar MAVLink endpoint signs by default with one shared 32-byte key:

* ``--mavlink-key SECRET`` (or ``COOPSAR_MAVLINK_SIGNING_KEY``): 64 hex digits as given,
  anything else hashed with SHA-256;
* ``--mavlink-key-file PATH`` (or ``COOPSAR_MAVLINK_KEY_FILE``): a file holding such a
  secret; without either, :data:`DEFAULT_KEY_FILE`, created (64 random hex digits, mode
  0600) by whichever of ``coopsar serve`` / ``sim vehicle`` / ``agent`` runs first, so
  processes started from the same directory share it;
* ``--mavlink-unsigned``: no signing at all, to talk to standard clients (MAVSDK, QGC,
  MAVProxy) that have no key. Loudly insecure on a shared network.

Receiving, :func:`install` replaces pymavlink's signature check with :class:`StreamVerifier`,
which fixes two things the MAVLink spec requires and pymavlink 2.4 does not do: the
signature is verified *before* a stream's timestamp is recorded (a wrong-key packet with a
far-future timestamp cannot block the real sender), and a packet whose signature fails is
dropped even when unsigned packets are allowed (``allow_unsigned`` admits only packets that
carry no signature at all). Replay state is per stream ``(link id, system, component)`` as
the spec defines it, never per UDP address: one parser must serve every address.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EPOCH_2015 = 1420070400
"""MAVLink signing timestamps count 10 microsecond units since 2015-01-01 UTC."""

NEW_STREAM_SLACK = 60 * 100_000
"""A new stream's first timestamp may be this far (one minute) behind our clock (the spec's rule)."""

DEFAULT_KEY_FILE = Path("runs/gcs/data/mavlink.key")
"""Key file used when none is named (the server's default data directory)."""

_TIMESTAMP = struct.Struct("<IH")


def now_timestamp() -> int:
    """The current signing timestamp (10 us units since 2015)."""
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * 100_000)


def signing_key(secret: str) -> bytes:
    """A 32-byte key: 64 hex digits as given, anything else hashed with SHA-256.

    Raises:
        ValueError: an empty secret.
    """
    s = secret.strip()
    if len(s) == 64:
        with contextlib.suppress(ValueError):
            return bytes.fromhex(s)
    if not s:
        raise ValueError("empty MAVLink signing secret")
    return hashlib.sha256(s.encode()).digest()


def load_or_create_key(path: Path, create: bool = True) -> bytes:
    """Read the key in ``path``; if it does not exist and ``create``, write a new random one (0600).

    Raises:
        ValueError: the file cannot be read or created, or is empty (naming the path).
    """
    try:
        return signing_key(path.read_text())
    except FileNotFoundError:
        if not create:
            raise ValueError(f"MAVLink key file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read MAVLink key file {path}: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"MAVLink key file {path}: {exc}") from None
    try:  # write a private temporary file, then link it into place: readers never see it half-written
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(32) + "\n")
        try:
            os.link(tmp, path)
        except FileExistsError:  # another process made it first: use theirs
            pass
        finally:
            tmp.unlink()
    except OSError as exc:
        raise ValueError(f"cannot create MAVLink key file {path}: {exc}") from None
    return load_or_create_key(path, create=False)


def resolve_key(key: str | None = None, key_file: Path | str | None = None, unsigned: bool = False) -> bytes | None:
    """The key a command uses: ``None`` if ``unsigned``; else ``key``, ``key_file``, the
    environment (``COOPSAR_MAVLINK_SIGNING_KEY``, ``COOPSAR_MAVLINK_KEY_FILE``), and finally
    :data:`DEFAULT_KEY_FILE` (created if missing).

    Raises:
        ValueError: an empty secret or an unreadable key file.
    """
    if unsigned:
        return None
    key = key or os.environ.get("COOPSAR_MAVLINK_SIGNING_KEY") or None
    if key:
        return signing_key(key)
    key_file = key_file or os.environ.get("COOPSAR_MAVLINK_KEY_FILE") or DEFAULT_KEY_FILE
    return load_or_create_key(Path(key_file))


@dataclass
class Rejection:
    """Why the last incoming frame was refused, with its claimed source."""

    reason: str
    sysid: int
    compid: int
    link_id: int | None = None


class StreamVerifier:
    """MAVLink 2 signature check with per-stream replay protection (see the module docstring).

    Args:
        signing: the pymavlink ``MAVLinkSigning`` of the parser (holds the key and streams).
        allow_unsigned: accept frames that carry no signature (never frames with a bad one).
    """

    def __init__(self, signing: Any, allow_unsigned: bool) -> None:
        self.signing = signing
        self.allow_unsigned = allow_unsigned
        self.last_rejection: Rejection | None = None
        self._bad_signature = False

    def check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's ``check_signature`` contract: True to accept this signed frame."""
        self._bad_signature = True
        link_id = msgbuf[-13]
        lo, hi = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
        ts = lo | (hi << 32)
        digest = hashlib.sha256(bytes(self.signing.secret_key) + bytes(msgbuf[:-6])).digest()[:6]
        if not secrets.compare_digest(digest, bytes(msgbuf[-6:])):
            return self._reject("bad signature (wrong key or altered frame)", src_system, src_component, link_id)
        stream = (link_id, src_system, src_component)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            return self._reject(f"replayed or stale timestamp {ts} <= {last}", src_system, src_component, link_id)
        if last is None and ts + NEW_STREAM_SLACK < max(self.signing.timestamp, now_timestamp()):
            return self._reject(f"new stream with an old timestamp {ts}", src_system, src_component, link_id)
        self.signing.stream_timestamps[stream] = ts
        self._bad_signature = False
        self.last_rejection = None
        return True

    def allow_unsigned_callback(self, _mav: object, _msg_id: int) -> bool:
        """pymavlink's hook, also called after a failed signature: only truly unsigned frames pass."""
        if self._bad_signature:
            self._bad_signature = False
            return False
        if not self.allow_unsigned:
            self.last_rejection = Rejection("unsigned frame (signing is required)", 0, 0)
        return self.allow_unsigned

    def begin_frame(self) -> None:
        """Forget the previous frame's verdict (call before parsing each datagram)."""
        self.last_rejection = None
        self._bad_signature = False

    def _reject(self, reason: str, sysid: int, compid: int, link_id: int) -> bool:
        self.last_rejection = Rejection(reason, sysid, compid, link_id)
        return False


def install(mav: Any, key: bytes, allow_unsigned: bool = False, link_id: int = 0) -> StreamVerifier:
    """Turn on signing for a pymavlink ``MAVLink`` object: outgoing frames are signed with
    ``key``; incoming frames are checked by a :class:`StreamVerifier` (returned).

    Raises:
        ValueError: a key that is not 32 bytes.
    """
    if len(key) != 32:
        raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
    verifier = StreamVerifier(mav.signing, allow_unsigned)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = now_timestamp()
    mav.signing.allow_unsigned_callback = verifier.allow_unsigned_callback
    mav.check_signature = verifier.check
    return verifier
