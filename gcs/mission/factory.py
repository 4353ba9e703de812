"""Building missions: from a scenario's mission spec (new) or from the store (resume).

The allocator is chosen per mission by name through :func:`gcs.allocation.registry.make_allocator`.
``auto`` (the anytime planner, 1 s deadline, planned off the event loop on the server: see
:mod:`gcs.mission.planning`) is the default; when it or the GAT cannot be built the mission
falls back to a baseline, says so on the log and in an ``allocator_fallback`` event, and
records both the requested and the actual method.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from coopsar.graph import WaypointGraph
from coopsar.scenario import DeliveryMission as DeliverySpec
from coopsar.scenario import MappingMission as MappingSpec
from coopsar.scenario import Scenario
from gcs.allocation.base import Allocator
from gcs.allocation.registry import make_allocator
from gcs.mission.base import Mission, MissionConfig
from gcs.mission.blocked import BlockedEdges
from gcs.mission.delivery import DeliveryMission, delivery_tasks
from gcs.mission.events import EventBus
from gcs.mission.mapping import MappingMission, mapping_tasks
from gcs.mission.records import Event, MissionRecord
from gcs.store import Store

log = logging.getLogger(__name__)

DEFAULT_ALLOCATOR = "auto"
"""The anytime planner with its 1 s deadline (:data:`gcs.allocation.auto.DEFAULT_DEADLINE_S`)."""
FALLBACK_ALLOCATOR = "greedy"


def build_allocator(name: str, bus: EventBus | None = None, mission_id: str | None = None) -> tuple[Allocator, str]:
    """The allocator called ``name``, or the fallback baseline when the GAT cannot load.

    Returns:
        ``(allocator, actual_name)``.

    Raises:
        ValueError: an unknown method name (never silently replaced).
    """
    try:
        return make_allocator(name), name
    except ValueError:
        raise
    except Exception as exc:
        if not name.startswith(("gat", "auto")):
            raise
        log.warning("%s allocator unavailable (%s); falling back to %s", name, exc, FALLBACK_ALLOCATOR)
        if bus is not None:
            bus.publish("allocator_fallback", mission_id, None, requested=name, used=FALLBACK_ALLOCATOR, error=str(exc))
        return make_allocator(FALLBACK_ALLOCATOR), FALLBACK_ALLOCATOR


def create_mission(
    scenario: Scenario,
    graph: WaypointGraph,
    spec_id: str,
    mission_id: str,
    scenario_id: str,
    bus: EventBus,
    store: Store | None = None,
    allocator: str = DEFAULT_ALLOCATOR,
    clock: Callable[[], float] = time.time,
    config: MissionConfig | None = None,
    start_nodes: dict[str, str] | None = None,
) -> Mission:
    """A new draft mission for the scenario's mission ``spec_id``, persisted and announced.

    ``start_nodes`` says where each UAV is now (a mission that follows another plans from
    where that one left them); a UAV not in it starts at its home node.

    Raises:
        KeyError: no mission ``spec_id`` in the scenario.
        ValueError: unknown allocator name.
    """
    spec = scenario.mission(spec_id)
    alloc, used = build_allocator(allocator, bus, mission_id)
    now = clock()
    record = MissionRecord(
        mission_id, scenario_id, spec_id, spec.type, used, created=now, updated=now, requested_allocator=allocator
    )
    if isinstance(spec, MappingSpec):
        tasks = mapping_tasks(spec, scenario.task_ids())
        mission: Mission = MappingMission(
            record, scenario, graph, alloc, tasks, bus, store, clock, config, start_nodes=start_nodes
        )
    elif isinstance(spec, DeliverySpec):
        mission = DeliveryMission(
            record, scenario, graph, alloc, delivery_tasks(spec), bus, store, clock, config, start_nodes=start_nodes
        )
    else:  # pragma: no cover - the schema has only these two
        raise ValueError(f"unsupported mission type {spec.type!r}")
    mission.persist_all()
    bus.publish(
        "mission_created",
        mission_id,
        None,
        name=spec_id,
        kind=spec.type,
        allocator=used,
        tasks=len(mission.tasks),
        start_nodes={u.id: u.node for u in mission.uavs.values()},
    )
    return mission


def restore_mission(
    record: MissionRecord,
    scenario: Scenario,
    graph: WaypointGraph,
    bus: EventBus,
    store: Store,
    clock: Callable[[], float] = time.time,
    config: MissionConfig | None = None,
) -> Mission:
    """Rebuild a mission from the store after a restart: tasks, UAV standings, open assignments."""
    alloc, used = build_allocator(record.requested_allocator or record.allocator, bus, record.id)
    record.allocator = used
    cls = MappingMission if record.kind == "mapping" else DeliveryMission
    mission = cls(
        record,
        scenario,
        graph,
        alloc,
        store.tasks(record.id),
        bus,
        store,
        clock,
        config,
        uavs=store.uavs(record.id),
        assignments=store.assignments(record.id),
    )
    mission.blocked = BlockedEdges.from_events(stored_events(store, record.id, ("edge_blocked", "edge_cleared")))
    done = sum(1 for t in mission.tasks.values() if t.status == "done")
    bus.publish(
        "mission_restored",
        record.id,
        None,
        state=record.state.value,
        done=done,
        total=len(mission.tasks),
        open_assignments=len(mission.open_assignments()),
        blocked_edges=len(mission.blocked),
    )
    return mission


def stored_events(store: Store, mission_id: str, kinds: tuple[str, ...], page: int = 1000) -> list[Event]:
    """Every stored event of these kinds for one mission, oldest first (read page by page)."""
    out: list[Event] = []
    for kind in kinds:
        since = 0
        while batch := store.events(mission_id, since=since, limit=page, kind=kind):
            out.extend(batch)
            since = batch[-1].seq
    return sorted(out, key=lambda e: e.seq)
