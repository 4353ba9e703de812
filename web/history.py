"""Mission history: every mission this database holds, with its report, after any restart.

Live missions are in ``runtime.missions``; a mission that ended before this server started
is only in the store. :func:`archived_mission` rebuilds such a mission read-only from its
stored tasks, UAV standings and assignments (no allocator runs, no event is published, it
is never made active) so that its snapshot and report are the same code as a live one's.
A replay of the flight (poses, paths, node states over time) can be added beside
:func:`history` from the same stored events: each entry carries what a timeline needs to
start (the mission's start and end times from its ``mission_state`` events).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from coopsar.graph import WaypointGraph
from coopsar.scenario import parse_scenario
from gcs.allocation.registry import make_allocator
from gcs.mission import DeliveryMission, EventBus, MappingMission, Mission
from gcs.mission.records import MissionRecord

if TYPE_CHECKING:
    from web.runtime import Runtime


def archived_mission(runtime: Runtime, record: MissionRecord) -> Mission:
    """A stored mission rebuilt for reading (snapshot, report, views); never flown.

    Raises:
        ValueError: its stored scenario no longer parses (the message names the mission).
    """
    try:
        scenario = parse_scenario(runtime.store.scenario(record.scenario_id), f"mission {record.id}")
    except KeyError:
        raise ValueError(f"mission {record.id}: its scenario {record.scenario_id} is not in the store") from None
    cls = MappingMission if record.kind == "mapping" else DeliveryMission
    return cls(
        record,
        scenario,
        WaypointGraph(scenario),
        make_allocator("greedy"),  # never asked: an archived mission allocates nothing
        runtime.store.tasks(record.id),
        EventBus(history=1),  # a private bus: reading must not publish
        runtime.store,
        runtime.clock,
        uavs=runtime.store.uavs(record.id),
        assignments=runtime.store.assignments(record.id),
    )


def has_map(runtime: Runtime, mission_id: str) -> bool:
    """A merged map is stored on disk, or scans of the mission are in the scan log."""
    return runtime.stored_map(mission_id) is not None or mission_id in runtime.maps


def history(runtime: Runtime) -> list[dict[str, Any]]:
    """Every stored mission, oldest first, with progress and whether it has a map."""
    out = []
    for r in runtime.store.missions():
        live = runtime.missions.get(r.id)
        tasks = list(live.tasks.values()) if live is not None else runtime.store.tasks(r.id)
        out.append(
            {
                "id": r.id,
                "kind": r.kind,
                "name": r.name,
                "state": (live.record if live is not None else r).state.value,
                "allocator": r.allocator,
                "created": r.created,
                "updated": r.updated,
                "done": sum(1 for t in tasks if t.status == "done"),
                "total": len(tasks),
                "has_map": has_map(runtime, r.id),
                "report": f"/api/missions/{r.id}/report",
            }
        )
    return sorted(out, key=lambda m: (m["created"], m["id"]))
