"""The demo's process handling: every child (and its children) is gone after success, failure or Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from coopsar.demo.processes import ProcessSet, free_port

pytestmark = pytest.mark.integration

# A child that forks a grandchild into its own process group, as uvicorn or numba workers would.
FAMILY = ["sh", "-c", "sleep 300 & echo $!; sleep 300"]


def alive(pid: int, settle_s: float = 2.0) -> bool:
    """True while ``pid`` runs; a process being killed gets ``settle_s`` to disappear."""
    deadline = time.monotonic() + settle_s
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.02)
    return _running(pid)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def grandchild(log: Path) -> int:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        text = log.read_text().strip()
        if text:
            return int(text.splitlines()[0])
        time.sleep(0.02)
    raise AssertionError("grandchild pid never printed")


def test_stop_all_kills_whole_groups(tmp_path: Path) -> None:
    procs = ProcessSet(tmp_path, grace_s=1.0)
    a = procs.start("a", FAMILY)
    b = procs.start(
        "b",
        [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(300)"],
    )
    pids = [a.pid, b.pid, grandchild(a.log_path)]
    assert all(_running(p) for p in pids)
    procs.stop_all()
    assert not any(alive(p) for p in pids)  # b ignored SIGTERM: it got SIGKILL after the grace period
    procs.stop_all()  # idempotent


def test_context_manager_cleans_up_on_failure(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="mission failed"), ProcessSet(tmp_path) as procs:
        child = procs.start("a", FAMILY)
        pids = [child.pid, grandchild(child.log_path)]
        raise RuntimeError("mission failed")
    assert not any(alive(p) for p in pids)


def test_ctrl_c_on_the_parent_cleans_up(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import signal, sys, time
        from pathlib import Path
        from coopsar.demo.processes import ProcessSet
        # A shell's background job starts with SIGINT ignored, and Python keeps it ignored:
        # restore Ctrl-C so the test does not depend on how pytest was launched.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with ProcessSet(Path({str(tmp_path)!r})) as procs:
            c = procs.start("a", {FAMILY!r})
            print(c.pid, flush=True)
            try:
                time.sleep(300)
            except KeyboardInterrupt:
                sys.exit(130)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=Path.cwd())
    child_pid = int(parent.stdout.readline())
    gc = grandchild(tmp_path / "a.log")
    assert _running(child_pid) and _running(gc)
    parent.send_signal(signal.SIGINT)
    assert parent.wait(10) in (130, -signal.SIGINT)
    assert not alive(child_pid) and not alive(gc)


def test_sigterm_on_the_parent_cleans_up(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import time
        from pathlib import Path
        from coopsar.demo.processes import ProcessSet
        procs = ProcessSet(Path({str(tmp_path)!r}))
        c = procs.start("a", {FAMILY!r})
        print(c.pid, flush=True)
        time.sleep(300)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=Path.cwd())
    child_pid = int(parent.stdout.readline())
    gc = grandchild(tmp_path / "a.log")
    parent.terminate()
    assert parent.wait(10) == 128 + signal.SIGTERM
    assert not alive(child_pid) and not alive(gc)


def test_free_port_is_bindable() -> None:
    import socket

    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        port = free_port(kind)
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", port))
