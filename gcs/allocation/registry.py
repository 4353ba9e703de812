"""Allocator factory: one name per method, so the server and the benchmark pick by name.

``auto`` (the default) is the anytime planner with a 1 s deadline; ``auto@SECONDS`` (e.g.
``auto@0.05``) picks another deadline, so a settings string such as
``COOPSAR_DEFAULT_ALLOCATOR=auto@0.5`` configures it without code.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gcs.allocation.base import Allocator

DEFAULT = "auto"


def _greedy(**kwargs: Any) -> Allocator:
    from gcs.allocation.greedy import GreedyAllocator

    return GreedyAllocator(**kwargs)


def _auction(**kwargs: Any) -> Allocator:
    from gcs.allocation.auction import AuctionAllocator

    return AuctionAllocator(**kwargs)


def _matching(**kwargs: Any) -> Allocator:
    from gcs.allocation.matching import MatchingAllocator

    return MatchingAllocator(**kwargs)


def _reference(**kwargs: Any) -> Allocator:
    from gcs.allocation.reference import ReferenceAllocator

    return ReferenceAllocator(**kwargs)


def _gat(**kwargs: Any) -> Allocator:
    from gcs.allocation.gat_allocator import GATAllocator

    return GATAllocator.load(**kwargs)


def _gat_ms(**kwargs: Any) -> Allocator:
    """Multi-start greedy decoding (one rollout per first task, the best kept)."""
    from gcs.allocation.gat_allocator import GATAllocator

    return GATAllocator.load(**({"multi_start": "tasks"} | kwargs))


def _gat_ms_aug(**kwargs: Any) -> Allocator:
    """Multi-start greedy decoding over :data:`AUGMENT` UAV orders too."""
    return _gat_ms(**({"augment": AUGMENT} | kwargs))


def _gat_ms_replan(**kwargs: Any) -> Allocator:
    """Multi-start decoding anew at every decision epoch: every (asker, task) start, every
    UAV order up to :data:`AUGMENT` (costly: meant for small teams and task counts)."""
    return _gat_ms(**({"multi_start": "pairs", "augment": AUGMENT, "replan": True} | kwargs))


AUGMENT = 8
"""UAV orders of ``gat-ms-aug`` (every one of them up to 3 UAVs: 2! = 2, 3! = 6)."""


def _auto(**kwargs: Any) -> Allocator:
    from gcs.allocation.auto import AutoAllocator

    return AutoAllocator(**kwargs)


FACTORIES: dict[str, Callable[..., Allocator]] = {
    "auto": _auto,
    "gat": _gat,
    "gat-ms": _gat_ms,
    "gat-ms-aug": _gat_ms_aug,
    "gat-ms-replan": _gat_ms_replan,
    "greedy": _greedy,
    "auction": _auction,
    "matching": _matching,
    "reference": _reference,
}
"""Method name -> factory taking the method's keyword options."""


def names() -> list[str]:
    """The registered method names, default first."""
    return list(FACTORIES)


def make_allocator(name: str = DEFAULT, **kwargs: Any) -> Allocator:
    """A fresh allocator of method ``name``.

    Args:
        name: one of :func:`names` ("auto", "gat", "gat-ms", "gat-ms-aug", "gat-ms-replan", "greedy",
            "auction", "matching", "reference"), or ``auto@SECONDS``.
        **kwargs: options of that method (for the "gat" family: ``weights=PATH``,
            ``sample=False``, ``multi_start``, ``augment``; for "auto": ``deadline_s``).

    Raises:
        ValueError: for an unknown name or a bad ``auto@`` deadline.
        FileNotFoundError: for "gat" when its weights file is missing.
    """
    if name.startswith("auto@"):
        text = name.removeprefix("auto@").removesuffix("s")
        try:
            deadline = float(text)
        except ValueError:
            deadline = float("nan")
        if not deadline > 0:
            raise ValueError(f"allocator {name!r}: the deadline after 'auto@' must be positive seconds, e.g. auto@0.5")
        return _auto(**({"deadline_s": deadline} | kwargs))
    try:
        factory = FACTORIES[name]
    except KeyError:
        raise ValueError(f"unknown allocator {name!r}; choose one of {', '.join(FACTORIES)}") from None
    return factory(**kwargs)
