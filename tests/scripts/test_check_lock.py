"""scripts/check_lock.py: the fresh install must be exactly the locked set."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("check_lock", ROOT / "scripts" / "check_lock.py")
assert _spec is not None and _spec.loader is not None
check_lock = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(check_lock)


def test_reads_pins_and_normalises_names(tmp_path: Path) -> None:
    lock = tmp_path / "constraints.txt"
    lock.write_text("# header\nNumba==0.68.1\ntyping_extensions==4.15.0  # note\n\n")
    assert check_lock.pinned(lock) == {"numba": "0.68.1", "typing-extensions": "4.15.0"}


def test_a_line_that_is_not_a_pin_is_named(tmp_path: Path) -> None:
    lock = tmp_path / "constraints.txt"
    lock.write_text("numba==0.68.1\nnumba>=0.60\n")
    with pytest.raises(SystemExit, match=r"constraints.txt:2: expected 'name==version', got 'numba>=0.60'"):
        check_lock.pinned(lock)


def test_every_kind_of_mismatch_is_reported() -> None:
    pins = {"numba": "0.68.1", "torch": "2.13.0", "gone": "1.0"}
    have = {"numba": "0.67.0", "torch": "2.13.0+cpu", "extra": "2.0", "pip": "26.0", "coopsar": "0.1.0"}
    assert check_lock.mismatches(pins, have) == [
        "gone: locked 1.0, not installed",
        "numba: locked 0.68.1, installed 0.67.0",
        "extra: installed 2.0, not in the lock",
    ]


def test_the_repository_lock_parses_and_pins_the_key_packages() -> None:
    pins = check_lock.pinned(ROOT / "constraints.txt")
    for name in ("torch", "numba", "llvmlite", "fastapi", "pytest", "hypothesis"):
        assert name in pins, name
    assert pins["torch"] == "2.13.0"


def test_exit_status_on_a_mismatch(tmp_path: Path) -> None:
    lock = tmp_path / "constraints.txt"
    lock.write_text("pytest==0.0.1\n")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "check_lock.py"), str(lock)], capture_output=True, text=True
    )
    assert proc.returncode == 1
    assert "pytest: locked 0.0.1, installed" in proc.stderr
