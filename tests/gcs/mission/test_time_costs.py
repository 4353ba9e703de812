"""A mission under the ``time`` cost model, against hand-computed figures on the ridge scenario.

H and T (1 m up) are joined over a ridge node U (3.5 m) or around it through L1, L2 (1 m).
Over the ridge: 2 x sqrt(3^2 + 2.5^2) = 7.81 m, but 2 x (3 / 0.6 + 2.5 / 0.3) = 26.67 s;
around: 14 m, 4 / 0.6 + 6 / 0.6 + 4 / 0.6 = 23.33 s. So the distance model flies over the
ridge and the time model around it, and the allocator sees the time with T's 1.5 s
pass-through dwell.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar.graph import WaypointGraph
from gcs.mission import EventBus, MissionConfig, create_mission
from tests.coopsar.test_costs import ridge_scenario
from tests.gcs.mission.scripted import FakeClock

OVER_M = 2 * math.hypot(3.0, 2.5)
AROUND_S = (4.0 + 6.0 + 4.0) / 0.6


def mission(costs: str):
    sc = ridge_scenario()
    clock = FakeClock()
    m = create_mission(sc, WaypointGraph(sc), "map", "m1", "s", EventBus(clock=clock), None, "greedy", clock,
                       MissionConfig(costs=costs))  # fmt: skip
    m.set_online("uav1", True)
    return m, clock


@pytest.mark.parametrize("costs", ["distance", "time"])
def test_allocation_costs_are_hand_computed(costs: str) -> None:
    m, _clock = mission(costs)
    state, rows, _tasks = m._allocation_state(["uav1"])
    assert rows == ["uav1"]
    want = OVER_M if costs == "distance" else AROUND_S + 1.5
    assert state.dist[0, 1] == pytest.approx(want)
    assert m.report()["cost_model"] == costs


@pytest.mark.parametrize(("costs", "path", "arrival"), [
    ("distance", ["H", "U", "T"], OVER_M / 0.6),
    ("time", ["H", "L1", "L2", "T"], AROUND_S),
])  # fmt: skip
def test_the_mission_flies_the_cheapest_path_and_times_it_by_the_model(costs: str, path: list, arrival: float) -> None:
    m, clock = mission(costs)
    out = m.start()
    (uav, msg) = out[0]
    assert uav == "uav1" and [p.node for p in msg.path] == path
    traj = m.trajectories["uav1"]
    assert traj.arrival - clock.t == pytest.approx(arrival)


def test_time_offsets_are_the_rest_of_the_leg_plus_dwell() -> None:
    sc = ridge_scenario(cruise=(0.6, 0.6))
    clock = FakeClock()
    m = create_mission(sc, WaypointGraph(sc), "map", "m1", "s", EventBus(clock=clock), None, "greedy", clock,
                       MissionConfig(costs="time"))  # fmt: skip
    m.set_online("uav1", True)
    assert [u for u, _msg in m.start()] == ["uav1"]
    clock.t += 10.0  # ten seconds into the 23.33 s leg
    state, rows, _ = m._allocation_state(["uav2"])
    i = rows.index("uav1")
    assert state.travelled[i] == pytest.approx(AROUND_S - 10.0 + 1.5)
    # uav2 has flown nothing in this mission: it is on the ground and owes its take-off
    assert np.all(state.travelled[[j for j in range(len(rows)) if j != i]] == m.costs.takeoff_s)
