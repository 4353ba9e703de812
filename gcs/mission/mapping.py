"""The mapping mission: visit every task node once, cooperatively, then go home.

Each task node is given to exactly one UAV (the allocator picks; the node path comes from
the waypoint graph through intermediate nodes). A task is done when its UAV reports
reaching it. When nothing is left to hand out, a UAV gets its return path: home, or the
mission's ``final_nodes`` entry for it, or nowhere when ``return_home`` is false.
"""

from __future__ import annotations

from coopsar.scenario import MappingMission as MappingSpec
from gcs.mission.base import Mission
from gcs.mission.records import TaskRecord


def mapping_tasks(spec: MappingSpec, task_ids: list[str]) -> list[TaskRecord]:
    """One task per node: the spec's ``tasks`` or every task node of the scenario."""
    nodes = spec.tasks if spec.tasks is not None else task_ids
    return [TaskRecord(id=n, node=n, kind="task", order=i) for i, n in enumerate(nodes)]


class MappingMission(Mission):
    """Cooperative coverage of task nodes (see the module docstring)."""

    kind = "mapping"

    @property
    def spec(self) -> MappingSpec:
        spec = self.scenario.mission(self.record.name)
        assert isinstance(spec, MappingSpec)
        return spec

    def final_node(self, uav_id: str) -> str:
        spec = self.spec
        if uav_id in spec.final_nodes:
            return spec.final_nodes[uav_id]
        if not spec.return_home:
            return self.uavs[uav_id].node
        return self.graph.home_node(uav_id)
