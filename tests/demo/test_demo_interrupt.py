"""Ctrl-C on the non-headless demo prints the report (it used to print only "interrupted").

The real ``coopsar demo`` runs as a process without ``--headless`` (its browser is the
``true`` command, through ``BROWSER``); once its UAVs are connected it gets SIGINT, as from
Ctrl-C, and a second one half a second later while it stops: the report is still printed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

# Not slow any more: since the SIGINT handler (a second Ctrl-C ignored from the instant of the
# first) it passed 3 runs in a row beside 3 busy-loop processes on 2 cores (22-29 s each). Two
# full-suite runs before that handler saw the demo not exit within 240 s; should it hang again,
# the test dumps the demo's thread stacks (faulthandler, SIGABRT) into the failure.
pytestmark = [pytest.mark.integration, pytest.mark.timeout(480)]

ROOT = Path(__file__).resolve().parents[2]


def test_ctrl_c_prints_the_report(tmp_path: Path) -> None:
    # faulthandler: if the demo does not exit, SIGABRT makes it print where each thread is stuck.
    env = {**os.environ, "BROWSER": "true", "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}
    cmd = [sys.executable, "-m", "coopsar", "demo", "--scenario", "sapience", "--missions", "mapping"]
    cmd += ["--run-dir", str(tmp_path / "run")]
    # stderr to a file, not a pipe read only at the end: a full pipe would block the demo's writes.
    err_path = tmp_path / "demo.stderr"
    err = err_path.open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    lines: list[str] = []
    connected = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "UAV(s) connected" in line:
                connected.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        assert connected.wait(180), "".join(lines)[-3000:]
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)  # an impatient second Ctrl-C while it stops
        try:
            proc.wait(timeout=240)  # stopping four processes and writing the report: minutes on a starved box
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # faulthandler dumps every thread's stack to stderr
            proc.wait(timeout=30)
            stacks = err_path.read_text()[-6000:]
            raise AssertionError(f"the demo did not exit 240 s after Ctrl-C; its stacks:\n{stacks}") from None
        reader.join(10)
        err.close()
        text = err_path.read_text()
    finally:
        err.close()
        if proc.poll() is None:
            proc.kill()
    out = "".join(lines)
    assert "demo failed: interrupted (Ctrl-C) before the missions were over" in text, text[-3000:]
    assert "coopsar demo: scenario sapience" in out and "result: FAILED" in out, out
    assert "failure: interrupted (Ctrl-C) before the missions were over" in out
    assert "interrupted\n" not in text.replace("(Ctrl-C) before the missions were over", ""), text
    assert proc.returncode == 1
    assert (tmp_path / "run" / "report.json").is_file()
