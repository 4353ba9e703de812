"""Allocator factory: one name per method, so the server and the benchmark pick by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gcs.allocation.base import Allocator

DEFAULT = "gat"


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


FACTORIES: dict[str, Callable[..., Allocator]] = {
    "gat": _gat,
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
        name: one of :func:`names` ("gat", "greedy", "auction", "matching", "reference").
        **kwargs: options of that method (for "gat": ``weights=PATH``, ``device``,
            ``sample=False``).

    Raises:
        ValueError: for an unknown name.
        FileNotFoundError: for "gat" when its weights file is missing.
    """
    try:
        factory = FACTORIES[name]
    except KeyError:
        raise ValueError(f"unknown allocator {name!r}; choose one of {', '.join(FACTORIES)}") from None
    return factory(**kwargs)
