"""Per-UAV views of the task graph, kept by the server as in the paper.

The paper's server "maintains a separate graph version for each UAV, dynamically updating
these graphs as new targets are assigned". Each :class:`GraphView` holds, for one UAV,
the status of every task node from that UAV's point of view (free, its own, claimed by a
peer, visited) and a version that increases with every change, so a client can tell a
stale copy. The allocator's state is built from the requesting UAV's view.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from gcs.mission.records import TaskRecord

NodeStatus = Literal["free", "mine", "claimed", "visited", "locked"]


@dataclass
class GraphView:
    """Task statuses as one UAV sees them.

    Attributes:
        uav_id: owner of the view.
        status: task id -> status (``locked``: not yet eligible, e.g. a synchronised delivery).
        holder: task id -> UAV holding it (claimed or mine).
        version: incremented on every change.
    """

    uav_id: str
    status: dict[str, NodeStatus] = field(default_factory=dict)
    holder: dict[str, str] = field(default_factory=dict)
    version: int = 0

    def update(self, task: TaskRecord, eligible: bool) -> bool:
        """Refresh one task's entry; returns True when it changed."""
        if task.status == "done":
            new: NodeStatus = "visited"
        elif task.status == "assigned":
            new = "mine" if task.uav == self.uav_id else "claimed"
        else:
            new = "free" if eligible else "locked"
        holder = task.uav if task.status == "assigned" and task.uav else None
        if self.status.get(task.id) == new and self.holder.get(task.id) == holder:
            return False
        self.status[task.id] = new
        if holder is None:
            self.holder.pop(task.id, None)
        else:
            self.holder[task.id] = holder
        self.version += 1
        return True

    def to_dict(self) -> dict[str, object]:
        return {
            "uav_id": self.uav_id,
            "version": self.version,
            "status": dict(self.status),
            "holder": dict(self.holder),
        }
