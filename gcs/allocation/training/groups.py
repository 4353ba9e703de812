"""The benchmark's seeded random groups and the cached reference figures for them.

Seeds are fixed here so that every run compares the same instances; training draws its
instances from seeds at or above :data:`TRAIN_SEED_BASE`, disjoint from these. The
reference solver is slow, so its result for every benchmark instance is cached in
``data/reference.json`` with the seed, the solver settings and a fingerprint of the
instance's cost matrix (a changed generator invalidates the entry instead of silently
comparing against the wrong yardstick).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gcs.allocation.instance import AllocationInstance, generated

CACHE = Path(__file__).parent / "data" / "reference.json"
TRAIN_SEED_BASE = 1_000_000


@dataclass(frozen=True)
class Group:
    """A benchmark group: ``count`` generated instances of ``n_uavs`` x ``n_tasks``.

    Attributes:
        n_uavs: UAVs per instance.
        n_tasks: tasks per instance.
        count: number of instances.
        seed0: first seed; instance ``i`` uses ``seed0 + i``.
        time_limit_s: OR-Tools time per setting for the reference (0 for exact search).
    """

    n_uavs: int
    n_tasks: int
    count: int
    seed0: int
    time_limit_s: float

    @property
    def label(self) -> str:
        return f"{self.n_uavs}x{self.n_tasks}"

    def seeds(self, limit: int | None = None) -> list[int]:
        k = self.count if limit is None else min(limit, self.count)
        return [self.seed0 + i for i in range(k)]

    def instances(self, limit: int | None = None) -> list[AllocationInstance]:
        return [generated(s, self.n_uavs, self.n_tasks) for s in self.seeds(limit)]


GROUPS: tuple[Group, ...] = (
    Group(2, 10, 100, 10_000, 0.0),
    Group(3, 20, 100, 20_000, 2.0),
    Group(5, 50, 50, 50_000, 5.0),
)


def fingerprint(instance: AllocationInstance) -> str:
    """Short hash of the cost matrix (rounded to the millimetre)."""
    return hashlib.sha1(np.round(instance.dist, 3).tobytes()).hexdigest()[:12]


@dataclass
class ReferenceEntry:
    """Cached reference result for one instance."""

    seed: int
    group: str
    fingerprint: str
    makespan: float
    total_distance: float
    routes: list[list[int]]
    method: str
    time_limit_s: float
    solve_s: float


def load_cache(path: Path = CACHE) -> dict[str, ReferenceEntry]:
    """Entries keyed by ``"<group>#<seed>"`` (empty when the file is missing)."""
    if not path.exists():
        return {}
    raw = json.loads(path.read_text())
    return {k: ReferenceEntry(**v) for k, v in raw["entries"].items()}


def save_cache(entries: dict[str, ReferenceEntry], path: Path = CACHE) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {
        "about": "Reference min-max open-path makespans of the benchmark groups (gcs/allocation/training/groups.py).",
        "entries": {k: asdict(v) for k, v in sorted(entries.items())},
    }
    path.write_text(json.dumps(body, indent=0, separators=(",", ":")) + "\n")


def solve_reference(instance: AllocationInstance, time_limit_s: float) -> tuple[ReferenceEntry, float]:
    """Solve one instance with the reference solver, warm-started from the best baseline."""
    from gcs.allocation.reference import exact_limit, solve_exact, solve_ortools
    from gcs.allocation.registry import make_allocator
    from gcs.allocation.training.rollout import rollout

    n = instance.n_uavs
    st, tt = instance.dist[:n, n:], instance.dist[n:, n:]
    t0 = time.perf_counter()
    if instance.n_tasks <= exact_limit(n):
        plan = solve_exact(st, tt)
    else:
        seeds = [rollout(make_allocator(name), instance) for name in ("greedy", "auction", "matching")]
        best = min(seeds, key=lambda r: r.makespan)
        plan = solve_ortools(st, tt, time_limit_s=time_limit_s, initial=best.routes)
    dt = time.perf_counter() - t0
    entry = ReferenceEntry(
        instance.seed if instance.seed is not None else -1,
        f"{n}x{instance.n_tasks}",
        fingerprint(instance),
        plan.makespan,
        float(plan.per_uav.sum()),
        plan.routes,
        plan.method,
        time_limit_s,
        round(dt, 3),
    )
    return entry, dt


def fill_cache(groups: tuple[Group, ...] = GROUPS, path: Path = CACHE, log: bool = True) -> dict[str, ReferenceEntry]:
    """Solve every benchmark instance missing from (or stale in) the cache; saves as it goes."""
    entries = load_cache(path)
    for group in groups:
        for inst in group.instances():
            key = f"{group.label}#{inst.seed}"
            old = entries.get(key)
            if old is not None and old.fingerprint == fingerprint(inst) and old.time_limit_s >= group.time_limit_s:
                continue
            entry, dt = solve_reference(inst, group.time_limit_s)
            entries[key] = entry
            save_cache(entries, path)
            if log:
                print(f"{key}: makespan {entry.makespan:.3f} by {entry.method} in {dt:.1f}s", flush=True)
    return entries


if __name__ == "__main__":
    fill_cache()
