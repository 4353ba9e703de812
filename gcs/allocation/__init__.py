"""Task allocation: the GAT allocator, classical baselines and the reference solver.

Every method implements :class:`gcs.allocation.base.Allocator`.
"""

from gcs.allocation.base import AllocationState, Allocator, Assignment

__all__ = ["AllocationState", "Allocator", "Assignment"]
