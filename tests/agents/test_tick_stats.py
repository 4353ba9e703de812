"""TickStats: overruns of the control tick, less the deliberate waits on autopilot commands."""

from __future__ import annotations

from agents.loop import TickStats


def test_a_long_tick_is_an_overrun() -> None:
    ticks = TickStats(budget_s=0.1)
    assert ticks.record(0.05) is False
    assert ticks.record(1.2) is True
    assert ticks.alarms == 1 and ticks.over_budget == 1 and ticks.max_s == 1.2


def test_waiting_on_the_take_off_commands_is_not_an_overrun() -> None:
    ticks = TickStats(budget_s=0.1)
    assert ticks.record(1.25, command_wait_s=1.2) is False  # 50 ms of own work
    assert ticks.alarms == 0 and ticks.over_budget == 0
    assert abs(ticks.last_s - 0.05) < 1e-9


def test_a_tick_slow_beyond_its_command_wait_still_counts() -> None:
    ticks = TickStats(budget_s=0.1)
    assert ticks.record(2.0, command_wait_s=1.2) is True  # 0.8 s of the loop's own time
    assert ticks.alarms == 1
