"""The compute thread counts of a process: torch's intra-op pool and numba's parallel pool.

Every entry point that computes (the CLI handlers, the onboard agent, the test suite's
top-level ``conftest.py``) calls :func:`use_threads` once, after deciding how many threads
it wants. It is the one place that sets them, through the libraries' own APIs.

Why not environment variables: numba re-reads every ``NUMBA_*`` variable at each compile
and refuses a changed ``NUMBA_NUM_THREADS`` once its pool has started. A module that wrote
that variable after numba was imported broke whichever process had already run a parallel
kernel, depending on import order (issue #28). Here nothing writes ``NUMBA_*``: numba's pool
keeps its default size (the CPU count) and :func:`numba.set_num_threads` picks how many of
those threads a parallel region uses. The OpenMP/BLAS variables are only given defaults, for
runtimes that load later and for child processes; numba does not watch them.

``numba.set_num_threads`` is per thread: it applies to the thread that calls it (and the
parallel regions that thread launches), so call :func:`use_threads` from the thread that
runs the kernels. The simulator's kernels are sequential unless
:func:`sim.raycast.set_parallel` turns the pool on.
"""

from __future__ import annotations

import os

#: Environment defaults for the OpenMP and BLAS runtimes (read once, when each one loads).
RUNTIME_VARIABLES: tuple[str, ...] = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def use_threads(threads: int = 1, *, torch: bool = True, numba: bool = True) -> int:
    """Run torch and numba on ``threads`` compute threads from now on.

    Args:
        threads: threads per library, >= 1. numba is capped at its pool size.
        torch: set torch's intra-op thread count (imports torch).
        numba: set numba's thread count for the calling thread (imports numba and starts
            its pool, whose size never changes afterwards). Starting the pool resets the
            calling thread's OpenMP count, torch's included; so a process that runs numba's
            parallel kernels and torch passes True here, and the pool starts before torch is set.

    Returns:
        The numba thread count in effect (``threads`` unless the pool is smaller), or
        ``threads`` when numba is left alone.

    Raises:
        ValueError: when ``threads`` is below 1.
    """
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    for var in RUNTIME_VARIABLES:
        os.environ.setdefault(var, str(threads))
    effective = threads
    if numba:
        # First: starting numba's pool (its OpenMP layer shares torch's libgomp) sets the
        # OpenMP thread count of the calling thread to the pool size, which is torch's
        # intra-op count. Set after it, torch kept 2 threads in every agent, whose policy
        # then took 250 ms a tick instead of 3 ms on a shared 2-core machine.
        import numba as _numba

        effective = min(threads, _numba.config.NUMBA_NUM_THREADS)
        _numba.set_num_threads(effective)
    if torch:
        import torch as _torch

        if _torch.get_num_threads() != threads:
            _torch.set_num_threads(threads)
    return effective
