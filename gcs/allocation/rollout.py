"""Event-driven mission simulator shared by the benchmark and the training environment.

The paper's server re-plans whenever a UAV reaches its node. :func:`rollout` reproduces
that: all UAVs start at their start nodes and ask for a task; every UAV then flies its
shortest path to its task at the same speed, and the next decision epoch is the moment the
first UAV arrives (all UAVs arriving at that same moment ask together). UAVs still in
flight keep their tasks (they appear in the state at the node they are flying to, with
``travelled`` counting that leg, i.e. where and when they will be free). A UAV given
``IDLE`` waits where it is and asks again at the next epoch.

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

from gcs.allocation.base import IDLE, AllocationState, Allocator
from gcs.allocation.instance import AllocationInstance

_TIE = 1e-9


class InvalidAssignmentError(RuntimeError):
    """An allocator broke the rules (unavailable task, a duplicate, or a stalled mission)."""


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


def check_assignment(state: AllocationState, assignment: NDArray[np.int64]) -> None:
    """Raise :class:`InvalidAssignmentError` unless ``assignment`` is legal for ``state``.

    Legal: shape ``(N,)``; every UAV that asked gets an available task or ``IDLE``; UAVs
    that did not ask keep ``IDLE`` or the task they hold; no task twice.
    """
    a = np.asarray(assignment)
    if a.shape != (state.n_uavs,):
        raise InvalidAssignmentError(f"assignment shape {a.shape}, expected {(state.n_uavs,)}")
    free = state.available()
    given = [int(k) for k in a if k != IDLE]
    if len(given) != len(set(given)):
        raise InvalidAssignmentError(f"two UAVs on one task: {a.tolist()}")
    for n, k in enumerate(a.tolist()):
        if k == IDLE:
            continue
        if not 0 <= k < state.n_tasks:
            raise InvalidAssignmentError(f"UAV {n}: task index {k} out of range")
        if state.needs[n]:
            if not free[k]:
                raise InvalidAssignmentError(f"UAV {n} given task {k}, which is visited or held")
        elif state.held[k] != n:
            raise InvalidAssignmentError(f"UAV {n} did not ask but was given task {k}")


def rollout(
    allocator: Allocator,
    instance: AllocationInstance,
    *,
    max_epochs: int | None = None,
    check: bool = True,
) -> RolloutResult:
    """Fly one mission with ``allocator`` and measure it.

    Args:
        allocator: any :class:`~gcs.allocation.base.Allocator`; ``reset()`` is called first.
        instance: the problem.
        max_epochs: horizon; default ``4 * (N + M)``.
        check: validate every assignment (raises :class:`InvalidAssignmentError`).

    Raises:
        InvalidAssignmentError: on an illegal assignment, or when tasks remain but every UAV
            is idle (the mission would never finish) or the horizon is reached.
    """
    n, m = instance.n_uavs, instance.n_tasks
    dist = instance.dist
    horizon = max_epochs if max_epochs is not None else 4 * (n + m)
    pos = np.arange(n)
    travelled = np.zeros(n)
    clock = np.zeros(n)
    now = 0.0
    visited = np.zeros(m, dtype=bool)
    held = np.full(m, IDLE, dtype=np.int64)
    target = np.full(n, IDLE, dtype=np.int64)
    needs = np.ones(n, dtype=bool)
    routes: list[list[int]] = [[] for _ in range(n)]
    latencies: list[float] = []
    allocator.reset()
    epochs = 0
    while not visited.all():
        if epochs >= horizon:
            raise InvalidAssignmentError(f"{allocator.name}: horizon of {horizon} epochs reached on {instance.name}")
        epochs += 1
        rows = np.where(target == IDLE, pos, n + np.maximum(target, 0))
        idx = np.concatenate([rows, np.arange(n, n + m)])
        state = AllocationState(
            dist[np.ix_(idx, idx)],
            visited.copy(),
            held.copy(),
            needs.copy(),
            travelled.copy(),
            instance.uav_ids,
            instance.task_ids,
        )
        t0 = time.perf_counter()
        assignment = np.asarray(allocator.allocate(state), dtype=np.int64)
        latencies.append(time.perf_counter() - t0)
        if check:
            check_assignment(state, assignment)
        for u in np.flatnonzero(needs):
            k = int(assignment[u])
            if k == IDLE:
                continue
            leg = dist[pos[u], n + k]
            travelled[u] += leg
            clock[u] = now + leg
            target[u], held[k] = k, u
        busy = target != IDLE
        if not busy.any():
            raise InvalidAssignmentError(
                f"{allocator.name}: every UAV idle with {int((~visited).sum())} tasks left on {instance.name}"
            )
        now = float(clock[busy].min())
        needs = busy & (clock <= now + _TIE)
        needs |= ~busy
        for u in np.flatnonzero(busy & needs):
            k = int(target[u])
            visited[k], held[k] = True, IDLE
            pos[u] = n + k
            routes[u].append(k)
            target[u] = IDLE
    per_uav = travelled.copy()
    lengths = [len(r) for r in routes]
    return RolloutResult(
        float(per_uav.sum()), float(per_uav.max()), max(lengths), sum(lengths), routes, per_uav, latencies, epochs
    )


def route_costs(instance: AllocationInstance, routes: list[list[int]]) -> NDArray[np.float64]:
    """Open-path length of each UAV's route (task indices, from its start)."""
    n = instance.n_uavs
    out = np.zeros(n)
    for u, r in enumerate(routes):
        nodes = [u] + [n + k for k in r]
        out[u] = float(sum(instance.dist[a, b] for a, b in itertools.pairwise(nodes)))
    return out
