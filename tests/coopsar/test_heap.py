"""Settling the heap freezes start-up's objects and leaves later garbage collectable."""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = """
import gc, json, weakref
import numpy  # a start-up import, as the server has many
from coopsar import heap

frozen = heap.settle()

class Node:
    pass

a, b = Node(), Node()
a.other, b.other = b, a  # a cycle made after start-up: only the collector frees it
probe = weakref.ref(a)
del a, b
gc.collect()
print(json.dumps({"frozen": frozen, "count": gc.get_freeze_count(), "cycle_freed": probe() is None}))
"""


def test_settle_freezes_start_up_and_later_cycles_are_still_collected() -> None:
    # in a fresh process: freezing is process-wide and would hold this test run's garbage
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True)
    out = json.loads(r.stdout)
    assert out["frozen"] == out["count"] > 10_000  # numpy alone brings tens of thousands
    assert out["cycle_freed"]
