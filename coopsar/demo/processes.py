"""Child processes of the demo: started in their own process groups, always cleaned up.

Every process the demo starts (the GCS server, one SITL vehicle and one agent per UAV)
runs in a new session, so it and anything it spawns form one process group that can be
signalled as a whole. :class:`ProcessSet` stops them all (SIGTERM, then SIGKILL after a
grace period, in reverse start order) when the demo ends, fails, or is interrupted, and
also from an ``atexit`` hook and SIGTERM/SIGHUP handlers, so an aborted demo leaves
nothing behind.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port the OS reports free on 127.0.0.1 (TCP by default, ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Child:
    """One started process: its name, command, log file and handle."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen
    started: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


class ProcessSet:
    """Starts processes in their own groups and guarantees they are stopped.

    Args:
        log_dir: where each child's combined stdout/stderr goes (``<name>.log``).
        grace_s: SIGTERM-to-SIGKILL grace period when stopping.
    """

    def __init__(self, log_dir: Path, grace_s: float = 3.0) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.grace_s = grace_s
        self.children: list[Child] = []
        self._closed = False
        self._old_handlers: dict[int, object] = {}
        atexit.register(self.stop_all)
        for sig in (signal.SIGTERM, signal.SIGHUP):
            with contextlib.suppress(ValueError):  # not the main thread: atexit still covers us
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.stop_all()
        raise SystemExit(128 + signum)

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Child:
        """Start ``argv`` in a new session with output to ``<log_dir>/<name>.log``."""
        if self._closed:
            raise RuntimeError("process set already stopped")
        log_path = self.log_dir / f"{name}.log"
        fh = open(log_path, "wb")  # noqa: SIM115 (the child owns it; closed below after fork)
        try:
            popen = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            )
        finally:
            fh.close()
        child = Child(name, argv, log_path, popen)
        self.children.append(child)
        return child

    def stop(self, child: Child, sig: int = signal.SIGTERM) -> int | None:
        """Stop one child's whole process group; returns its exit code."""
        if child.alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.popen.wait(timeout=self.grace_s)
        # Whatever is left in the group (the leader past its grace, or what it spawned) is killed.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pid, signal.SIGKILL)
        child.popen.wait(timeout=5.0)
        return child.popen.returncode

    def kill(self, child: Child) -> None:
        """SIGKILL one child's group at once (the fault test's crash)."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pid, signal.SIGKILL)
        child.popen.wait(timeout=5.0)

    def stop_all(self) -> None:
        """Stop every child, newest first. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        for child in reversed(self.children):
            try:
                self.stop(child)
            except Exception as exc:  # keep stopping the others whatever one does
                print(f"demo: could not stop {child.name} (pid {child.pid}): {exc}", file=sys.stderr)
        for sig, handler in self._old_handlers.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, handler)
        atexit.unregister(self.stop_all)

    def __enter__(self) -> ProcessSet:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop_all()
