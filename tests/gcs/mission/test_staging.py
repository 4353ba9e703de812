"""Staged hand-out (``PlanHooks.stage``): a batch of assignments goes out over event-loop steps.

A mission start with the server's hooks hands the first UAV its task at once and the
others on the following loop steps (as many per step as fit ``STAGE_STEP_S``; all that
are left once staging took ``STAGE_MAX_S``), each checked again at its turn.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from coopsar import protocol as proto
from coopsar.generate import GeneratorConfig, generate_scenario
from coopsar.graph import WaypointGraph
from gcs.mission import planning
from gcs.mission.base import Command, Mission
from gcs.mission.planning import PlanHooks, loop_spawn
from tests.gcs.mission.conftest import Rig


class Staged:
    """A greedy sapience mapping mission whose hooks stage hand-outs on the running loop."""

    def __init__(self, rig) -> None:
        self.rig = rig
        self.m: Mission = rig.mission("mapping", "greedy")
        self.fleet = rig.fleet(self.m)
        self.tasks: set[asyncio.Task[None]] = set()
        self.delivered: list[list[Command]] = []
        self.m.attach_planning(PlanHooks(spawn=lambda c: loop_spawn(c, self.tasks), deliver=self._deliver, stage=True))

    def _deliver(self, fn: Callable[[], list[Command]]) -> None:
        with self.rig.store.transaction():
            out = fn()
        self.delivered.append(out)
        self.fleet.deliver(out)


def _assignments(out: list[Command]) -> list[tuple[str, proto.Assignment]]:
    return [(u, msg) for u, msg in out if isinstance(msg, proto.Assignment)]


def test_a_start_hands_out_one_assignment_now_and_the_rest_on_later_loop_steps(rig) -> None:
    async def main() -> tuple[list[Command], list[list[Command]], Staged]:
        s = Staged(rig)
        s.fleet.connect_all()
        first = s.m.start()
        assert len(s.m.staged) == len(s.m.uavs) - 1
        assert s.delivered == [], "nothing staged may run inside the start's own loop turn"
        await s.m.staging_settled()
        return first, s.delivered, s

    first, later, s = asyncio.run(main())
    now = _assignments(first)
    rest = [a for out in later for a in _assignments(out)]
    assert len(now) == 1
    assert sorted(u for u, _ in now + rest) == sorted(s.m.uavs)
    tasks = [a.task for _, a in now + rest]
    assert len(set(tasks)) == len(tasks), f"a task handed out twice: {tasks}"
    assert all(s.m.uavs[u].assignment_id is not None for u in s.m.uavs)


def test_a_staged_uav_that_asked_first_is_skipped_at_its_turn(rig) -> None:
    async def main() -> tuple[list[Command], list[list[Command]], Staged]:
        s = Staged(rig)
        s.fleet.connect_all()
        s.m.start()
        waiting = s.m.staged[0][0]
        asked = s.m.handle_request(waiting, proto.TaskRequest(request_id=7))
        await s.m.staging_settled()
        return asked, s.delivered, s

    asked, later, s = asyncio.run(main())
    ((uav, a),) = _assignments(asked)
    assert a.request_id == 7
    assert not [x for out in later for x in _assignments(out) if x[0] == uav], "a second assignment to the same UAV"
    assert s.m.current(uav).id == a.assignment_id


def test_a_mission_paused_before_a_staged_turn_hands_nothing_out_and_resume_dispatches(rig) -> None:
    async def main() -> tuple[list[list[Command]], list[Command], Staged]:
        s = Staged(rig)
        s.fleet.connect_all()
        s.m.start()
        s.m.pause()
        await s.m.staging_settled()
        resumed = s.m.resume()
        await s.m.staging_settled()
        return list(s.delivered), resumed, s

    later, resumed, s = asyncio.run(main())
    assert not [x for out in later for x in _assignments(out)]
    assert all(s.m.current(u) is not None for u in s.m.uavs), "resume hands the skipped UAV a task"
    assert _assignments(resumed)


def _steps_of_staged_deliveries(rig, monkeypatch, step_s: float, max_s: float) -> list[int]:
    """Start a mission with staging constants patched; the loop step of each staged delivery."""
    monkeypatch.setattr(planning, "STAGE_STEP_S", step_s)
    monkeypatch.setattr(planning, "STAGE_MAX_S", max_s)

    async def main() -> list[int]:
        step = [0]

        async def ticker() -> None:
            while True:
                step[0] += 1
                await asyncio.sleep(0)

        tick = asyncio.create_task(ticker())
        s = Staged(rig)
        at: list[int] = []
        deliver = s._deliver
        s._deliver = lambda fn: (at.append(step[0]), deliver(fn))  # type: ignore[method-assign]
        s.m.attach_planning(PlanHooks(spawn=lambda c: loop_spawn(c, s.tasks), deliver=s._deliver, stage=True))
        s.fleet.connect_all()
        first = s.m.start()
        assert len(_assignments(first)) == 1
        await s.m.staging_settled()
        tick.cancel()
        assert sum(len(_assignments(out)) for out in s.delivered) == len(s.m.uavs) - 1
        return at

    return asyncio.run(main())


def test_staging_spreads_over_loop_steps_and_hands_out_the_rest_at_once_past_its_cap(tmp_path, monkeypatch) -> None:
    scenario = generate_scenario(7, GeneratorConfig(n_uavs=6, n_tasks=12, n_walls=2, n_obstacles=4))
    graph = WaypointGraph(scenario)
    one_each = _steps_of_staged_deliveries(Rig(scenario, graph, tmp_path / "a.db"), monkeypatch, 0.0, 1e9)
    assert len(one_each) == 5 and len(set(one_each)) == 5, "one assignment per loop step"
    capped = _steps_of_staged_deliveries(Rig(scenario, graph, tmp_path / "b.db"), monkeypatch, 0.0, -1.0)
    assert len(capped) == 5 and len(set(capped)) == 1, "past the cap, the rest in one step"
