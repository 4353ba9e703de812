"""Task allocation at run time: the GAT allocator, classical baselines, the reference solver
and the anytime planner.

Every method implements :class:`gcs.allocation.base.Allocator`. Training and the benchmark
are in :mod:`gcs.allocation.training`, which nothing here imports.
"""

from gcs.allocation.base import AllocationState, Allocator, Assignment

__all__ = ["AllocationState", "Allocator", "Assignment"]
