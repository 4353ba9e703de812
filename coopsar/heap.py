"""The garbage collector in a long-running process: keep start-up's heap out of its passes.

CPython's full (generation 2) collection walks every tracked object. A ground station
holds torch, open3d, numba, pydantic and viser after start-up, several hundred thousand
objects that live as long as the process, so each full pass took 80 to 150 ms on the
event loop (``coopsar bench server``: the slowest task-request round trips of a run were
the one full pass it had). :func:`settle` moves what is alive after start-up into the
permanent generation (``gc.freeze``), so later passes walk only what the mission made.
"""

from __future__ import annotations

import gc


def settle() -> int:
    """Collect once, then freeze every object alive now out of later collections.

    Call it once, when a process has loaded what it keeps for its lifetime. Objects made
    before it that die later are still freed by reference counting; only cycles among
    them would stay (start-up's are collected by the pass here).

    Returns:
        The number of objects frozen.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


__all__ = ["settle"]
