"""Thread counts are set through the libraries' APIs, in any import order (issue #28)."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from coopsar.threads import use_threads

ROOT = Path(__file__).resolve().parents[2]


def test_rejects_fewer_than_one_thread() -> None:
    with pytest.raises(ValueError, match="threads must be >= 1, got 0"):
        use_threads(0)


#: A numba parallel kernel (running it starts numba's pool), for the scripts below.
TOTAL = """
@numba.njit(parallel=True)
def total(a):
    s = 0.0
    for i in numba.prange(a.shape[0]):
        s += a[i]
    return s
"""


def _run(*parts: str) -> subprocess.CompletedProcess[str]:
    """Run the script made of ``parts`` (each dedented on its own) in a fresh interpreter."""
    script = "\n".join(textwrap.dedent(p) for p in parts)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_after_the_pool_has_started() -> None:
    """numba's pool already running at its default size, then a thread count, then a new compile."""
    proc = _run(
        """
        import os
        import numba, numpy as np
        """,
        TOTAL,
        """
        total(np.ones(64))                       # starts the pool
        from coopsar.threads import use_threads
        n = use_threads(1)

        @numba.njit(parallel=True)               # a compile re-reads numba's environment
        def double(a):
            out = np.empty_like(a)
            for i in numba.prange(a.shape[0]):
                out[i] = 2 * a[i]
            return out

        assert double(np.ones(8)).sum() == 16
        import torch
        print(n, numba.get_num_threads(), torch.get_num_threads(),
              sorted(k for k in os.environ if k.startswith("NUMBA_")))
        """,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "1", "1", "[]"]


def test_torch_keeps_one_thread_in_a_fresh_process() -> None:
    """The agent's order: nothing started, then one thread, then a parallel kernel and torch.

    numba's pool start sets the OpenMP count of the thread to the pool size; torch shares that
    count, so a torch set before the pool started came back as 2 (every agent's policy ran
    on two spinning threads, 250 ms ticks on a shared 2-core machine).
    """
    proc = _run(
        """
        from coopsar.threads import use_threads
        n = use_threads(1)
        import numba, numpy as np, torch
        """,
        TOTAL,
        """
        assert total(np.ones(64)) == 64
        print(n, numba.get_num_threads(), torch.get_num_threads())
        """,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "1", "1"]


def test_more_threads_than_the_pool_are_capped() -> None:
    proc = _run(
        """
        import numba
        from coopsar.threads import use_threads
        print(use_threads(10_000, torch=False), numba.config.NUMBA_NUM_THREADS, numba.get_num_threads())
        """
    )
    assert proc.returncode == 0, proc.stderr
    effective, pool, current = proc.stdout.split()
    assert effective == pool == current


def test_no_module_writes_numba_variables() -> None:
    """Writing ``NUMBA_*`` after numba may be imported is the defect of issue #28."""
    assignment = re.compile(r"environ(\.setdefault\(|\[|\.update\()[^\n]*NUMBA_")
    loop = re.compile(r"for \w+ in \([^)]*NUMBA_[^)]*\):\s*\n\s*os\.environ")
    offenders = []
    for folder in ("coopsar", "sim", "agents", "gcs", "web", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == Path(__file__).resolve():
                continue
            text = path.read_text()
            offenders += [f"{path.relative_to(ROOT)}: {m.group(0)!r}" for m in assignment.finditer(text)]
            offenders += [f"{path.relative_to(ROOT)}: {m.group(0)!r}" for m in loop.finditer(text)]
    assert offenders == []
