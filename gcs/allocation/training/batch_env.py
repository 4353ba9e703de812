"""The batched simulator training flies its missions in: :func:`gcs.allocation.decoding.run_batch`.

It lives in the runtime package since the multi-start decoding of the allocator
(:func:`gcs.allocation.decoding.multi_start`) flies the same missions; this module keeps
the training package's name for it.
"""

from __future__ import annotations

from gcs.allocation.decoding import BatchResult, run_batch

__all__ = ["BatchResult", "run_batch"]
