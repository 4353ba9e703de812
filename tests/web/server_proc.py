"""The real server as a subprocess (``python -m coopsar serve``) for integration tests."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx

OPERATOR = "operator-token-0123"
VIEWER = "viewer-token-0123"
UAV_TOKENS = {"uav1": "link-uav1-secret", "uav2": "link-uav2-secret"}


def write_config(path: Path, **over: Any) -> Path:
    """Write a server settings file; an override of ``None`` leaves that setting at its default."""
    cfg = {
        "db": str(path.parent / "gcs.db"),
        "data_dir": str(path.parent / "data"),
        "operator_tokens": [OPERATOR],
        "viewer_tokens": [VIEWER],
        "uav_tokens": UAV_TOKENS,
        "mavlink_port": 0,
        "default_allocator": "greedy",
        "link_timeout_s": 1.5,
        **over,
    }
    path.write_text(json.dumps({k: v for k, v in cfg.items() if v is not None}))
    return path


class ServerProcess:
    def __init__(self, config: Path, port: int = 0) -> None:
        self.config = config
        self.port = port
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []

    def start(self, timeout: float = 60.0) -> ServerProcess:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("COOPSAR_CONFIG", None)
        cmd = [sys.executable, "-m", "coopsar", "serve", "--config", str(self.config), "--port", str(self.port)]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=Path(__file__).parents[2]
        )
        found = threading.Event()

        def pump() -> None:
            assert self.proc is not None and self.proc.stdout is not None
            for line in self.proc.stdout:
                self.lines.append(line.rstrip())
                m = re.search(r"listening on http://[\d.]+:(\d+)", line)
                if m:
                    self.port = int(m.group(1))
                    found.set()

        threading.Thread(target=pump, daemon=True).start()
        if not found.wait(timeout):
            self.kill()
            raise RuntimeError("server did not start:\n" + "\n".join(self.lines[-30:]))
        end = time.time() + timeout
        while time.time() < end:
            try:
                if self.get("/api/health").status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.1)
        raise RuntimeError("server not healthy")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/uav"

    def get(self, path: str, token: str = OPERATOR, **kw: Any) -> httpx.Response:
        return httpx.get(self.url + path, headers={"Authorization": f"Bearer {token}"}, timeout=10, **kw)

    def post(self, path: str, body: Any = None, token: str = OPERATOR) -> httpx.Response:
        return httpx.post(self.url + path, json=body or {}, headers={"Authorization": f"Bearer {token}"}, timeout=10)

    def kill(self) -> None:
        """SIGKILL: no shutdown handlers run, as in a crash."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()
