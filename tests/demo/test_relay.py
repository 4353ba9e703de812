"""The link-outage relay, as a real process between two loopback sockets."""

from __future__ import annotations

import json
import signal
import socket
import socketserver
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coopsar.demo.processes import Child, ProcessSet

pytestmark = pytest.mark.integration


class _Echo(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        while data := self.request.recv(65536):
            self.request.sendall(data)


@pytest.fixture
def echo() -> Iterator[int]:
    srv = socketserver.ThreadingTCPServer(("127.0.0.1", 0), _Echo)
    srv.daemon_threads = True
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    yield srv.server_address[1]
    srv.shutdown()
    srv.server_close()


def _ready(child: Child) -> dict:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        for line in child.log_path.read_text().splitlines():
            if line.startswith("{") and json.loads(line)["event"] == "ready":
                return json.loads(line)
        time.sleep(0.05)
    raise AssertionError(f"relay never ready: {child.log_tail()}")


def _events(child: Child) -> list[str]:
    return [json.loads(x)["event"] for x in child.log_path.read_text().splitlines() if x.startswith("{")]


def _wait_for(child: Child, event: str) -> None:
    deadline = time.monotonic() + 10
    while event not in _events(child):
        assert time.monotonic() < deadline, f"no {event} in {_events(child)}"
        time.sleep(0.02)


def _recv(s: socket.socket, n: int, timeout: float) -> bytes:
    s.settimeout(timeout)
    out = b""
    try:
        while len(out) < n:
            chunk = s.recv(n - len(out))
            if not chunk:
                break
            out += chunk
    except TimeoutError:
        pass
    return out


def test_relay_pipes_goes_silent_and_comes_back(tmp_path: Path, echo: int) -> None:
    with ProcessSet(tmp_path) as procs:
        relay = procs.start("relay", [sys.executable, "-m", "coopsar.demo.relay", "--upstream", f"127.0.0.1:{echo}"])
        port = _ready(relay)["port"]
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            s.sendall(b"hello")
            assert _recv(s, 5, 5.0) == b"hello"
            relay.popen.send_signal(signal.SIGUSR1)
            _wait_for(relay, "link_cut")
            s.sendall(b"during")
            assert _recv(s, 6, 1.0) == b""  # silence, but the connection stays open
            with socket.create_connection(("127.0.0.1", port), timeout=5) as s2:  # a new one is held too
                s2.sendall(b"new")
                assert _recv(s2, 3, 0.5) == b""
                relay.popen.send_signal(signal.SIGUSR2)
                _wait_for(relay, "link_restored")
                assert _recv(s, 6, 5.0) == b"during"  # nothing was lost, only delayed
                assert _recv(s2, 3, 5.0) == b"new"
        assert _events(relay).count("open") == 2


def test_relay_refuses_a_bad_upstream(tmp_path: Path) -> None:
    import subprocess

    r = subprocess.run(
        [sys.executable, "-m", "coopsar.demo.relay", "--upstream", "nowhere"], capture_output=True, text=True
    )
    assert r.returncode == 2 and "--upstream must be host:port, got 'nowhere'" in r.stderr
