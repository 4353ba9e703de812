"""The GAT allocator behind the :class:`~gcs.allocation.base.Allocator` interface."""

from __future__ import annotations

from pathlib import Path

WEIGHTS = Path(__file__).parent / "weights" / "gat.pt"


class GATAllocator:
    """Placeholder until the trained weights ship (see gcs/allocation/weights/README.md)."""

    name = "gat"

    @classmethod
    def load(cls, weights: str | Path | None = None, **_: object) -> GATAllocator:
        path = Path(weights) if weights else WEIGHTS
        raise FileNotFoundError(f"GAT weights not found at {path}; train them with `coopsar train allocation`")
