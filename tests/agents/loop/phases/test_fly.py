"""The fly phase: the climb cap at the edge's height and the hand-over of a slow policy.

Flights run the agent's loop in lock step with the simulator (:class:`agents.lockstep.LockstepFlight`)
with scripted policies, so each rule is met by the behaviour that needs it: a policy that
climbs as fast as it may, under a slab no sensor sees, and one that creeps along an open edge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from agents.lockstep import FlightConfig, LockstepFlight
from agents.loop.phases.fly import edge_climb_cap
from agents.path import EdgeHeight
from coopsar.scenario import Scenario, parse_scenario


class ScriptedPolicy:
    """Turns toward its goal and flies a fixed normalised forward speed and climb."""

    def __init__(self, forward: float, climb: float, cruise_only_facing: bool = False) -> None:
        self.forward, self.climb, self.cruise_only_facing = forward, climb, cruise_only_facing

    def act(self, _depth: NDArray, _scan: NDArray, state: NDArray) -> NDArray[np.float64]:
        theta = math.atan2(float(state[1]), float(state[2]))
        fwd = self.forward * max(0.0, math.cos(theta)) if self.cruise_only_facing else self.forward
        return np.array([fwd, float(np.clip(2.0 * theta, -1.0, 1.0)), self.climb])


def _hall(boxes: list[dict], a: tuple[float, float, float], b: tuple[float, float, float]) -> Scenario:
    """A 12 x 4 x 4.4 m hall holding ``boxes``, with the one edge ``A``-``B`` (home at ``A``)."""
    return parse_scenario(
        {
            "name": "fly phase",
            "arena": {"min": [0.0, 0.0, 0.0], "max": [14.0, 4.0, 4.4], "boxes": boxes},
            "uavs": [{"id": "u1", "home": {"position": [a[0], a[1], 0.0]}, "radius": 0.4}],
            "graph": {
                "nodes": [
                    {"id": "A", "position": list(a), "kind": "home"},
                    {"id": "B", "position": list(b), "kind": "task"},
                ],
                "edges": [["A", "B"]],
            },
        },
        "fly phase test",
    )


def _fly(s: Scenario, policy: ScriptedPolicy, yaw: float, limit_s: float) -> tuple[LockstepFlight, list[np.ndarray]]:
    """Fly ``A -> B`` until arrival, contact or ``limit_s`` vehicle seconds; the flight and its positions."""
    a, b = s.node("A").position, s.node("B").position
    flight = LockstepFlight(s, a, yaw, policy, None, seed=5, cfg=FlightConfig())
    flight.assign([("A", a), ("B", b)], task="B")
    track = []
    while flight.t < limit_s and not flight.collided and not flight.loop.tasks_done:
        flight.tick()
        track.append(flight.position)
    return flight, track


def _overrides(flight: LockstepFlight) -> set[str]:
    return {o for e in flight.events.events if e["event"] == "trace" for o in e["overrides"]}


def test_the_climb_cap_follows_the_edge_and_stops_at_its_height() -> None:
    edge = EdgeHeight(z=1.2, grade=0.1, direction=np.array([1.0, 0.0]))
    # on the edge, flying along it at 1 m/s: the edge's climb plus the pull up to the margin
    assert edge_climb_cap(1.2, np.array([1.0, 0.0]), edge, 0.05, 1.0) == pytest.approx(0.1 + 0.05)
    # flying away from the edge's direction asks for no climb of its own
    assert edge_climb_cap(1.2, np.array([-1.0, 0.0]), edge, 0.05, 1.0) == pytest.approx(0.05)
    # above the edge's height plus the margin: no climb, and no push down either
    assert edge_climb_cap(1.5, np.array([1.0, 0.0]), edge, 0.05, 1.0) == 0.0


def test_a_climb_under_a_slab_keeps_to_the_edge_and_never_touches_the_ceiling() -> None:
    """The mezzanine of issue 18: from under a slab (underside 2.07 m) to a node 0.75 m higher
    beyond its edge; the straight edge keeps 0.13 m of margin at the slab's edge, and nothing
    onboard sees the slab overhead. A policy that climbs as fast as it may (the old loop also
    climbed first there) touches it; the cap keeps the UAV at the edge's height."""
    slab = {"id": "slab", "kind": "platform", "min": [3.5, 0.0, 2.07], "max": [14.0, 4.0, 2.27]}
    a, b = (10.0, 2.0, 1.0), (1.0, 2.0, 1.75)
    flight, track = _fly(_hall([slab], a, b), ScriptedPolicy(forward=1.0, climb=1.0), math.pi, 60.0)
    assert not flight.collided and flight.min_margin > 0.05  # the edge itself keeps 0.13 m
    assert flight.loop.tasks_done == ["B"]
    p = np.array(track)
    edge_z = a[2] + np.clip((a[0] - p[:, 0]) / (a[0] - b[0]), 0.0, 1.0) * (b[2] - a[2])
    under = p[:, 0] > 3.5
    assert float(np.max(p[under, 2] - edge_z[under])) < flight.loop.cfg.edge_climb_margin + 0.03
    assert "edge_climb" in _overrides(flight)


def test_a_policy_creeping_along_an_open_edge_is_handed_to_the_tracker() -> None:
    """The aisle strip of issue 18: the learned policy crept at 0.25 m/s where the safety layer
    asked for no slowing; a 12 m edge at 0.2 m/s takes 60 s, past the course's 40 s leg."""
    flight, _ = _fly(_hall([], (1.0, 2.0, 1.0), (13.0, 2.0, 1.0)), ScriptedPolicy(forward=0.2, climb=0.0), 0.0, 40.0)
    assert flight.loop.tasks_done == ["B"] and not flight.collided
    assert flight.t < 30.0  # vehicle time: 4 s creeping, then 0.6 m/s
    assert "track:slow" in _overrides(flight)


def test_a_policy_that_turns_first_then_cruises_keeps_the_edge() -> None:
    """Turning toward the edge is no slowness: the window runs only while the UAV faces its aim."""
    policy = ScriptedPolicy(forward=0.8, climb=0.0, cruise_only_facing=True)
    flight, _ = _fly(_hall([], (1.0, 2.0, 1.0), (13.0, 2.0, 1.0)), policy, math.pi / 2, 40.0)
    assert flight.loop.tasks_done == ["B"]
    assert not {"track:slow", "track:stalled"} & _overrides(flight)


def test_an_edge_behind_the_nose_starts_with_a_turn_in_place() -> None:
    """A reversal at a pass-through node: the policy would turn at its own 1 rad/s while
    barely moving; the loop turns in place at ``turn_rate`` first, holding its point, and
    hands the faced edge to the policy."""
    policy = ScriptedPolicy(forward=0.8, climb=0.0, cruise_only_facing=True)
    flight, _ = _fly(_hall([], (7.0, 2.0, 1.0), (13.0, 2.0, 1.0)), policy, math.pi, 40.0)
    assert flight.loop.tasks_done == ["B"] and not flight.collided
    traces = [e for e in flight.events.events if e["event"] == "trace"]
    turning = [e for e in traces if "turn" in e["overrides"]]
    assert turning and traces.index(turning[-1]) < len(traces) - 1  # the turn ends, the edge is flown
    assert max(abs(c) for e in turning for c in (e["cmd"][0], e["cmd"][1])) < 0.1  # in place
    assert max(abs(e["cmd"][3]) for e in turning) > 1.5  # faster than the policy's 1 rad/s
    after = traces[traces.index(turning[-1]) + 1]
    assert abs(math.atan2(math.sin(after["yaw"]), math.cos(after["yaw"]))) < math.radians(20.0)
    # held its point: nothing moved it more than a few centimetres while it turned
    p = np.array([e["pos"] for e in turning])
    assert float(np.max(np.linalg.norm(p[:, :2] - p[0, :2], axis=1))) < 0.1


def test_an_edge_ahead_of_the_nose_is_flown_without_a_turn() -> None:
    """Within 45 degrees of the aim the policy steers from the first tick (and no turn)."""
    policy = ScriptedPolicy(forward=0.8, climb=0.0, cruise_only_facing=True)
    flight, _ = _fly(_hall([], (1.0, 2.0, 1.0), (13.0, 2.0, 1.0)), policy, math.radians(30.0), 40.0)
    assert flight.loop.tasks_done == ["B"]
    assert "turn" not in _overrides(flight)
