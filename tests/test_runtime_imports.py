"""The server and the agent load no training code (each checked in a fresh interpreter).

import-linter's contracts (``pyproject.toml``) check the static imports; this checks what a
real import leaves in ``sys.modules``, lazy imports at module level included.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TRAINING = ("gcs.allocation.training", "agents.guidance.training")

_PROBE = """
import importlib, json, pkgutil, sys
for name in {modules!r}:
    importlib.import_module(name)
if {walk!r}:
    import gcs.allocation as pkg
    for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
        if not info.name.endswith(".training"):
            importlib.import_module(info.name)
print(json.dumps(sorted(sys.modules)))
"""


def _loaded(modules: tuple[str, ...], walk: bool = False) -> list[str]:
    """Module names in ``sys.modules`` of a fresh interpreter after importing ``modules``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE.format(modules=modules, walk=walk)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _training(loaded: list[str]) -> list[str]:
    return [m for m in loaded if any(m == t or m.startswith(t + ".") for t in TRAINING)]


@pytest.mark.parametrize(
    ("modules", "walk", "expect"),
    [
        (("web.app",), False, "web.app"),
        (("agents.loop",), False, "agents.loop"),
        ((), True, "gcs.allocation.gat_allocator"),
    ],
    ids=["web.app", "agents.loop", "gcs.allocation runtime"],
)
def test_runtime_loads_no_training_module(modules: tuple[str, ...], walk: bool, expect: str) -> None:
    loaded = _loaded(modules, walk)
    assert expect in loaded  # the probe did import what it checks
    assert _training(loaded) == []


def test_the_probe_sees_a_training_module_when_one_is_imported() -> None:
    loaded = _loaded(("gcs.allocation.training.train",))
    assert "gcs.allocation.training.train" in _training(loaded)
