"""Mission simulator used by the benchmark: fly one mission with an allocator and measure it.

The dynamics are :class:`gcs.allocation.env.AllocationEnv`'s (the paper's server
re-plans whenever a UAV reaches its node): decision epochs at arrivals, UAVs in flight
keep their tasks, a UAV given ``IDLE`` waits and asks again at the next epoch.

Makespan model: open paths. UAVs do not return home, so the makespan is the largest
distance flown by one UAV until the last task is done, matching the OR-Tools open-path
model of the reference solver (:mod:`gcs.allocation.reference`).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.allocation.base import Allocator
from gcs.allocation.env import AllocationEnv, EnvConfig, InvalidAssignmentError, check_assignment
from gcs.allocation.instance import AllocationInstance

__all__ = ["InvalidAssignmentError", "RolloutResult", "check_assignment", "rollout", "route_costs"]


@dataclass
class RolloutResult:
    """Outcome of one mission.

    Attributes:
        total_distance: metres flown by all UAVs together.
        makespan: the largest distance flown by one UAV (open paths).
        steps: moves between nodes of the busiest UAV, i.e. the number of joint moves a
            synchronous team needs (the paper's "steps").
        moves: task-to-task moves of all UAVs together.
        routes: the task indices each UAV visited, in order.
        per_uav: metres flown by each UAV.
        latencies_s: wall time of every ``allocate`` call.
        epochs: number of decision epochs.
    """

    total_distance: float
    makespan: float
    steps: int
    moves: int
    routes: list[list[int]]
    per_uav: NDArray[np.float64]
    latencies_s: list[float] = field(default_factory=list)
    epochs: int = 0


def rollout(
    allocator: Allocator,
    instance: AllocationInstance,
    *,
    max_epochs: int | None = None,
    check: bool = True,
    offsets: NDArray[np.float64] | None = None,
) -> RolloutResult:
    """Fly one mission with ``allocator`` (``reset()`` first) and measure it.

    Args:
        allocator: any :class:`~gcs.allocation.base.Allocator`.
        instance: the problem.
        max_epochs: horizon; default ``4 * (N + M)``.
        check: strict mode: raise on an illegal assignment instead of holding UAVs idle.
        offsets: cost each UAV has already flown (default zeros), counted in the makespan.

    Raises:
        InvalidAssignmentError: on an illegal assignment (with ``check``), when tasks remain
            but every UAV is idle, or when the horizon is reached.
    """
    env = AllocationEnv(instance, EnvConfig(horizon=max_epochs, strict=True))
    state = env.reset(offsets)
    allocator.reset()
    latencies: list[float] = []
    done = False
    while not done:
        t0 = time.perf_counter()
        assignment = np.asarray(allocator.allocate(state), dtype=np.int64)
        latencies.append(time.perf_counter() - t0)
        if not check:
            env.config = EnvConfig(horizon=max_epochs, strict=False)
        state, _, done, info = env.step(assignment)
        if info.truncated:
            raise InvalidAssignmentError(f"{allocator.name}: horizon reached on {instance.name}")
    per_uav = env.travelled.copy()
    lengths = [len(r) for r in env.routes]
    return RolloutResult(
        float(per_uav.sum()),
        float(per_uav.max()),
        max(lengths),
        sum(lengths),
        env.routes,
        per_uav,
        latencies,
        env.epochs,
    )


def route_costs(instance: AllocationInstance, routes: list[list[int]]) -> NDArray[np.float64]:
    """Open-path length of each UAV's route (task indices, from its start)."""
    n = instance.n_uavs
    out = np.zeros(n)
    for u, r in enumerate(routes):
        nodes = [u] + [n + k for k in r]
        out[u] = float(sum(instance.dist[a, b] for a, b in itertools.pairwise(nodes)))
    return out
