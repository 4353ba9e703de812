"""Allocation problem instances: start nodes, task nodes and their shortest-path costs.

An :class:`AllocationInstance` is the static part of a mission as the allocator sees it:
one start node per UAV, the task nodes and the ``(N+M, N+M)`` matrix of shortest
collision-free path lengths between them (rows ``0..N-1`` are the UAV starts). The
benchmark, the reference solver and the training environment all work on instances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsar.costs import CostModel
from coopsar.scenario import MappingMission, Scenario


@dataclass(frozen=True)
class AllocationInstance:
    """A min-max open-path task-allocation instance.

    Attributes:
        dist: ``(N+M, N+M)`` shortest path costs (metres, or seconds with dwell under the
            time model of :mod:`coopsar.costs`); rows ``0..N-1`` are the UAV
            start nodes, rows ``N..N+M-1`` the tasks.
        n_uavs: ``N``.
        name: label used in benchmark tables.
        seed: generator seed, or ``None`` for a shipped scenario.
        uav_ids: UAV ids in row order.
        task_ids: task node ids in order.
    """

    dist: NDArray[np.float64]
    n_uavs: int
    name: str = "instance"
    seed: int | None = None
    uav_ids: tuple[str, ...] = field(default=())
    task_ids: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        p = self.dist.shape[0]
        if self.dist.ndim != 2 or self.dist.shape != (p, p):
            raise ValueError(f"dist must be square, got shape {self.dist.shape}")
        if not 1 <= self.n_uavs < p:
            raise ValueError(f"need at least one UAV and one task, got n_uavs={self.n_uavs} for {p} points")
        if not np.all(np.isfinite(self.dist)):
            raise ValueError(f"instance {self.name!r}: some task is unreachable from some start (inf distance)")

    @property
    def n_tasks(self) -> int:
        return self.dist.shape[0] - self.n_uavs


def cost_model(costs: CostModel | str, scenario: Scenario) -> CostModel:
    """``costs`` as a model: a name (``distance``/``time``) gets the scenario team's speeds."""
    return costs if isinstance(costs, CostModel) else CostModel.for_scenario(scenario, costs)


def from_scenario(
    scenario: Scenario, mission_id: str | None = None, costs: CostModel | str = "distance"
) -> AllocationInstance:
    """The instance of a scenario's mapping mission: UAV home nodes as starts, its tasks.

    Args:
        scenario: a validated scenario.
        mission_id: a mapping mission id; default the first mapping mission, or all task
            nodes when the scenario has none.
        costs: the cost model (:mod:`coopsar.costs`) or its name; with ``time`` the matrix
            is in seconds, mapping pass-through dwell and each UAV's take-off from its home
            (:meth:`~coopsar.costs.CostModel.start_dwell`) included.

    Raises:
        ValueError: when ``mission_id`` is not a mapping mission of the scenario.
    """
    from coopsar.costs import CostTable
    from coopsar.graph import WaypointGraph

    model = cost_model(costs, scenario)
    graph = WaypointGraph(scenario)
    mapping = [m for m in scenario.missions if isinstance(m, MappingMission)]
    if mission_id is not None:
        chosen = [m for m in mapping if m.id == mission_id]
        if not chosen:
            raise ValueError(f"scenario {scenario.name!r} has no mapping mission {mission_id!r}")
        mapping = chosen
    tasks = (mapping[0].tasks if mapping and mapping[0].tasks else None) or scenario.task_ids()
    uav_ids = tuple(u.id for u in scenario.uavs)
    starts = [graph.index[graph.home_node(u)] for u in uav_ids]
    dwell = [model.dwell("pass_through")] * len(tasks)
    dist = CostTable(graph, model).matrix(starts, [graph.index[t] for t in tasks], dwell)
    dist[: len(starts), len(starts) :] += model.start_dwell(grounded=True)  # every UAV starts at home, landed
    return AllocationInstance(dist, len(starts), scenario.name, None, uav_ids, tuple(tasks))


def generated(seed: int, n_uavs: int, n_tasks: int, costs: CostModel | str = "distance") -> AllocationInstance:
    """A seeded random instance from :func:`coopsar.generate.generate_scenario`."""
    from coopsar.generate import GeneratorConfig, generate_scenario

    scenario = generate_scenario(seed, GeneratorConfig(n_uavs=n_uavs, n_tasks=n_tasks))
    inst = from_scenario(scenario, costs=costs)
    return AllocationInstance(inst.dist, n_uavs, f"{n_uavs}x{n_tasks}#{seed}", seed, inst.uav_ids, inst.task_ids)
