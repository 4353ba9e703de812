"""Check that the installed distributions are exactly the ones constraints.txt pins.

Run by `make test` (and so by CI) after set-up: a fresh install that resolved something
else than the lock means set-up no longer reproduces the versions the suite passed with.
Local version labels (torch's ``+cpu``) are ignored. Exit status 1 names every mismatch.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

#: Installed by venv/pip themselves or by this project; not pinned.
UNPINNED = {"pip", "setuptools", "wheel", "coopsar"}


def _name(raw: str) -> str:
    return re.sub(r"[-_.]+", "-", raw).lower()


def pinned(lock: Path) -> dict[str, str]:
    """``name -> version`` from the lock's ``name==version`` lines."""
    pins: dict[str, str] = {}
    for number, line in enumerate(lock.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if m is None:
            raise SystemExit(f"check_lock: {lock}:{number}: expected 'name==version', got {line!r}")
        pins[_name(m.group(1))] = m.group(2)
    return pins


def installed() -> dict[str, str]:
    return {_name(d.metadata["Name"]): d.version for d in metadata.distributions()}


def mismatches(pins: dict[str, str], have: dict[str, str]) -> list[str]:
    problems = []
    for name, version in sorted(pins.items()):
        got = have.get(name)
        if got is None:
            problems.append(f"{name}: locked {version}, not installed")
        elif got.split("+", 1)[0] != version.split("+", 1)[0]:
            problems.append(f"{name}: locked {version}, installed {got}")
    extra = sorted(n for n in have if n not in pins and n not in UNPINNED)
    problems += [f"{n}: installed {have[n]}, not in the lock" for n in extra]
    return problems


def main() -> int:
    lock = Path(sys.argv[1] if len(sys.argv) > 1 else "constraints.txt")
    problems = mismatches(pinned(lock), installed())
    for p in problems:
        print(f"check_lock: {p}", file=sys.stderr)
    if problems:
        print(f"check_lock: {len(problems)} mismatch(es) with {lock}; rerun scripts/setup.sh", file=sys.stderr)
        return 1
    print(f"check_lock: installed versions match {lock}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
