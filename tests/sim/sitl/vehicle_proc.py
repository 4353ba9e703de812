"""Start ``coopsar sim vehicle`` as a real process for the conformance tests, read its ready line."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


@contextlib.contextmanager
def sitl_vehicle(
    *extra: str, speed: float = 2.0, mavlink: str = "udpin:127.0.0.1:0", sensors: str | None = "none"
) -> Iterator[dict]:
    """Run one SITL vehicle (sapience, uav1; sensors off unless ``sensors`` is None, the
    vehicle's default channel); yield its ready info with ``proc``."""
    cmd = [sys.executable, "-m", "coopsar", "sim", "vehicle", "--scenario", "sapience", "--uav", "uav1"]
    cmd += ["--mavlink", mavlink, "--speed", str(speed), *([] if sensors is None else ["--sensors", sensors])]
    # Standard clients (MAVSDK, QGC, an unsigned ground station) have no key: run unsigned
    # unless the test passes its own signing options.
    cmd += [*([] if any(a.startswith("--mavlink-key") for a in extra) else ["--mavlink-unsigned"]), *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            raise RuntimeError(f"vehicle did not start: {proc.stderr.read() if proc.stderr else ''}")
        info = json.loads(line)
        assert info["event"] == "ready"
        info["proc"] = proc
        yield info
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
