"""The allocation interface shared by the GAT allocator, the baselines and the server.

At a decision epoch the server builds an :class:`AllocationState` from the waypoint
graph's shortest-path distances and the mission's task bookkeeping, and asks an
:class:`Allocator` for the next task of every UAV that needs one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

IDLE = -1
"""Task index meaning "no task" (the paper's idle task k = 0)."""


@dataclass(frozen=True)
class AllocationState:
    """What an allocator sees at one decision epoch.

    Attributes:
        dist: ``(P, P)`` shortest collision-free path lengths between the points of
            interest: the first ``N`` rows are the UAVs' current positions (their current
            nodes), the next ``M`` are the tasks (rows and columns of the graph's ``dist``). For a
            UAV in flight, give the node it is flying to and count that leg in
            ``travelled`` (where and when it will be free): the benchmark and training
            simulator (:mod:`gcs.allocation.env`) do so, and the learned allocator was
            trained on it.
        visited: ``(M,)`` True for completed tasks.
        held: ``(M,)`` index of the UAV that holds each task, or ``IDLE`` when free.
        needs: ``(N,)`` True for the UAVs that ask for a task now; the others keep theirs.
        travelled: ``(N,)`` metres each UAV has flown so far in this mission.
        uav_ids: ids of the UAVs, in row order.
        task_ids: node ids of the tasks, in order.
    """

    dist: NDArray[np.float64]
    visited: NDArray[np.bool_]
    held: NDArray[np.int64]
    needs: NDArray[np.bool_]
    travelled: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    uav_ids: tuple[str, ...] = ()
    task_ids: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n, m = len(self.needs), len(self.visited)
        if self.dist.shape != (n + m, n + m):
            raise ValueError(f"dist must be {(n + m, n + m)} for {n} UAVs and {m} tasks, got {self.dist.shape}")
        if self.travelled is None:
            object.__setattr__(self, "travelled", np.zeros(n))

    @property
    def n_uavs(self) -> int:
        return len(self.needs)

    @property
    def n_tasks(self) -> int:
        return len(self.visited)

    def uav_to_task(self) -> NDArray[np.float64]:
        """``(N, M)`` distance from each UAV to each task."""
        n = self.n_uavs
        return self.dist[:n, n:]

    def task_to_task(self) -> NDArray[np.float64]:
        """``(M, M)`` distances between tasks."""
        n = self.n_uavs
        return self.dist[n:, n:]

    def available(self) -> NDArray[np.bool_]:
        """``(M,)`` tasks that may be given out: not visited and not held by anyone."""
        return ~self.visited & (self.held == IDLE)


Assignment = NDArray[np.int64]
"""``(N,)`` task index for each UAV (``IDLE`` for none); rows of UAVs that did not ask keep
``IDLE`` unless the method reassigns them. Never two UAVs on one task."""


def assignment_matrix(assignment: Assignment, n_tasks: int) -> NDArray[np.int8]:
    """The paper's ``{0,1}^{N x (M+1)}`` matrix: column 0 is idle, column k+1 is task k."""
    out = np.zeros((len(assignment), n_tasks + 1), dtype=np.int8)
    out[np.arange(len(assignment)), np.asarray(assignment) + 1] = 1
    return out


@runtime_checkable
class Allocator(Protocol):
    """A task-allocation method."""

    name: str

    def reset(self) -> None:
        """Forget any plan; called at the start of a mission."""

    def allocate(self, state: AllocationState) -> Assignment:
        """Next task for each UAV in ``state.needs`` (only available tasks, no duplicates)."""
        ...
