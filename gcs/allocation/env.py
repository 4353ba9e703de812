"""The allocation environment: one mission, stepped one decision epoch at a time.

Dynamics (shared by the anytime planner's whole-mission runs, :func:`gcs.allocation.anytime.fly`,
by :func:`gcs.allocation.training.rollout.rollout` and by training): all UAVs start
at their start nodes and ask for a task; each flies its shortest path to its task at the
same speed; the next epoch is the moment the first UAV arrives (all UAVs arriving then
ask together). UAVs in flight keep their tasks and appear in the state at the node they
fly to, with ``travelled`` counting that leg (where and when they will be free). A UAV
given ``IDLE`` waits and asks again at the next epoch (waiting costs no distance).

Reward of a step, the paper's ``r_t = dC_t - lambda_d dD_t - lambda_c C_t``:

- ``dC_t``: tasks completed between this epoch and the next;
- ``dD_t``: metres assigned in this step above the greedy baseline, i.e. for every UAV
  that asked, its leg minus the leg to its nearest free task;
- ``C_t``: 1 when the assignment sent two UAVs to one task or a UAV to a task that was
  visited or held (a conflict at a node); those UAVs are held idle instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.instance import AllocationInstance

_TIE = 1e-9


class InvalidAssignmentError(RuntimeError):
    """An allocator broke the rules (unavailable task, a duplicate, or a stalled mission)."""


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


@dataclass(frozen=True)
class EnvConfig:
    """Reward weights and horizon.

    Attributes:
        lambda_d: weight of the extra distance ``dD`` (per metre).
        lambda_c: weight of the conflict indicator ``C``.
        horizon: epochs before truncation; default ``4 * (N + M)``.
        strict: raise :class:`InvalidAssignmentError` on an illegal assignment instead of
            penalising it (the benchmark uses strict mode).
    """

    lambda_d: float = 0.05
    lambda_c: float = 1.0
    horizon: int | None = None
    strict: bool = False


@dataclass
class StepInfo:
    """Terms of one step's reward."""

    completed: int
    extra_distance: float
    collision: bool
    truncated: bool = False


@dataclass
class AllocationEnv:
    """One mission on ``instance``; call :meth:`reset`, then :meth:`step` until done."""

    instance: AllocationInstance
    config: EnvConfig = field(default_factory=EnvConfig)

    def reset(self, offsets: NDArray[np.float64] | None = None) -> AllocationState:
        """Start the mission; ``offsets`` is the cost each UAV has already flown (default zeros)."""
        n, m = self.instance.n_uavs, self.instance.n_tasks
        self.pos = np.arange(n)
        self.travelled = np.zeros(n) if offsets is None else np.asarray(offsets, dtype=np.float64).copy()
        self.clock = np.zeros(n)
        self.now = 0.0
        self.visited = np.zeros(m, dtype=bool)
        self.held = np.full(m, IDLE, dtype=np.int64)
        self.target = np.full(n, IDLE, dtype=np.int64)
        self.needs = np.ones(n, dtype=bool)
        self.routes: list[list[int]] = [[] for _ in range(n)]
        self.epochs = 0
        self.state = self._state()
        return self.state

    @property
    def horizon(self) -> int:
        i = self.instance
        return self.config.horizon if self.config.horizon is not None else 4 * (i.n_uavs + i.n_tasks)

    @property
    def done(self) -> bool:
        return bool(self.visited.all())

    def _state(self) -> AllocationState:
        n, m = self.instance.n_uavs, self.instance.n_tasks
        rows = np.where(self.target == IDLE, self.pos, n + np.maximum(self.target, 0))
        idx = np.concatenate([rows, np.arange(n, n + m)])
        return AllocationState(
            self.instance.dist[np.ix_(idx, idx)],
            self.visited.copy(),
            self.held.copy(),
            self.needs.copy(),
            self.travelled.copy(),
            self.instance.uav_ids,
            self.instance.task_ids,
        )

    def _legalise(self, assignment: NDArray[np.int64]) -> tuple[NDArray[np.int64], bool]:
        state = self.state
        free = state.available()
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        seen: set[int] = set()
        collision = False
        for u in np.flatnonzero(state.needs):
            k = int(assignment[u])
            if k == IDLE:
                continue
            if not 0 <= k < state.n_tasks or not free[k] or k in seen:
                collision = True
                continue
            seen.add(k)
            out[u] = k
        return out, collision

    def step(self, assignment: NDArray[np.int64]) -> tuple[AllocationState, float, bool, StepInfo]:
        """Apply ``assignment`` for the UAVs that asked and run to the next epoch.

        Returns:
            ``(state, reward, done, info)``; ``done`` is True when every task is complete
            or the horizon is reached (``info.truncated``).

        Raises:
            InvalidAssignmentError: in strict mode, on an illegal assignment or a stall.
        """
        n = self.instance.n_uavs
        dist = self.instance.dist
        assignment = np.asarray(assignment, dtype=np.int64)
        if self.config.strict:
            check_assignment(self.state, assignment)
            collision = False
        else:
            assignment, collision = self._legalise(assignment)
        free = self.state.available()
        extra = 0.0
        for u in np.flatnonzero(self.needs):
            k = int(assignment[u])
            if k == IDLE:
                continue
            leg = dist[self.pos[u], n + k]
            extra += leg - float(dist[self.pos[u], n + np.flatnonzero(free)].min())
            self.travelled[u] += leg
            self.clock[u] = self.now + leg
            self.target[u], self.held[k] = k, u
        self.epochs += 1
        busy = self.target != IDLE
        completed = 0
        if busy.any():
            self.now = float(self.clock[busy].min())
            arrive = busy & (self.clock <= self.now + _TIE)
            for u in np.flatnonzero(arrive):
                k = int(self.target[u])
                self.visited[k], self.held[k] = True, IDLE
                self.pos[u] = n + k
                self.routes[u].append(k)
                self.target[u] = IDLE
                completed += 1
            self.needs = arrive | ~busy
        elif not self.done:
            if self.config.strict:
                raise InvalidAssignmentError(
                    f"every UAV idle with {int((~self.visited).sum())} tasks left on {self.instance.name}"
                )
            self.needs = np.ones(n, dtype=bool)
        truncated = not self.done and self.epochs >= self.horizon
        if truncated and self.config.strict:
            raise InvalidAssignmentError(f"horizon of {self.horizon} epochs reached on {self.instance.name}")
        cfg = self.config
        reward = completed - cfg.lambda_d * extra - cfg.lambda_c * float(collision)
        self.state = self._state()
        return self.state, reward, self.done or truncated, StepInfo(completed, extra, collision, truncated)
