"""The onboard agent flies without the training package: importing it loads no training module."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

_PROBE = """
import sys
import agents.loop, agents.cli, agents.lockstep
from agents.guidance.policy import GuidancePolicy
from coopsar.cli.main import build
build()
GuidancePolicy.load()
loaded = sorted(m for m in sys.modules if m.startswith("agents.guidance.training"))
print(",".join(loaded) or "none")
"""


def test_agent_loop_cli_and_shipped_policy_load_no_training_module() -> None:
    """The command line registers the training commands (their argparse options, in
    ``agents.guidance.training.cli``); their handlers import the training code only when run."""
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "agents.guidance.training,agents.guidance.training.cli", out.stdout
    bare = _PROBE.replace("from coopsar.cli.main import build\nbuild()\n", "")
    assert "build()" not in bare
    out = subprocess.run(
        [sys.executable, "-c", bare], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "none", out.stdout


def test_the_probe_sees_a_training_import() -> None:
    """The check can fail: importing a training module shows up in ``sys.modules``."""
    probe = _PROBE.replace("import agents.loop,", "import agents.guidance.training.teacher, agents.loop,")
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert "agents.guidance.training.teacher" in out.stdout.strip().splitlines()[-1]
