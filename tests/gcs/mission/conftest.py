"""Fixtures for mission tests: the sapience graph and a mission factory on a fake clock."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from coopsar.graph import WaypointGraph
from coopsar.scenario import Scenario
from gcs.mission import EventBus, Mission, create_mission
from gcs.store import SqliteStore, scenario_hash
from tests.gcs.mission.scripted import FakeClock, ScriptedFleet


@pytest.fixture(scope="session")
def sapience_graph(sapience: Scenario) -> WaypointGraph:
    return WaypointGraph(sapience)


class Rig:
    def __init__(self, scenario: Scenario, graph: WaypointGraph, db: Path) -> None:
        self.scenario = scenario
        self.graph = graph
        self.clock = FakeClock()
        self.bus = EventBus(history=100000, clock=self.clock)
        self.events: list = []
        self.bus.subscribe(self.events.append)
        self.store = SqliteStore(db)
        self.bus.subscribe(self.store.add_event)
        self.scenario_id = self.store.add_scenario(scenario.name, scenario.model_dump(mode="json"))
        assert self.scenario_id == scenario_hash(scenario.model_dump(mode="json"))

    def mission(self, spec: str, allocator: str = "greedy", mission_id: str = "m1") -> Mission:
        return create_mission(
            self.scenario, self.graph, spec, mission_id, self.scenario_id, self.bus, self.store, allocator, self.clock
        )

    def fleet(self, mission: Mission) -> ScriptedFleet:
        return ScriptedFleet(mission, self.clock)

    def kinds(self, kind: str) -> list:
        return [e for e in self.events if e.kind == kind]


@pytest.fixture
def rig(sapience: Scenario, sapience_graph: WaypointGraph, tmp_path: Path) -> Callable[[], Rig]:
    return Rig(sapience, sapience_graph, tmp_path / "gcs.db")
