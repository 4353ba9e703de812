"""Control-tick durations (:class:`TickStats`) and the overrun rule."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TickStats:
    """Control-tick durations: a tick longer than its budget leaves the last setpoint flying blind.

    ``record`` returns True for a tick over ``alarm`` budgets (reported as an ``overrun``
    event, at most once a second), so a starved CPU shows up in the onboard log instead of
    as an unexplained crash. The time a tick deliberately spent off budget is not counted
    (:meth:`agents.loop.onboard.OnboardLoop.off_budget`): waits on autopilot commands (arm,
    the 1.2 s setpoint lead before offboard: the vehicle is on the ground or streaming the
    loop's own setpoint meanwhile, and counting them made every take-off an operator alert),
    and the wait for the next sensor frame, which is the loop's pacing (counted, it put the
    median tick at the budget and a third of all ticks "over" it).
    """

    budget_s: float
    alarm: float = 3.0
    count: int = 0
    over_budget: int = 0
    alarms: int = 0
    max_s: float = 0.0
    last_s: float = 0.0
    _recent: list[float] = field(default_factory=list)
    _last_alarm: float = -math.inf

    def record(self, seconds: float, command_wait_s: float = 0.0) -> bool:
        """Count one tick of ``seconds``, of which ``command_wait_s`` were waits on autopilot commands."""
        seconds = max(0.0, seconds - command_wait_s)
        self.count += 1
        self.last_s = seconds
        self.max_s = max(self.max_s, seconds)
        self.over_budget += seconds > self.budget_s
        self._recent.append(seconds)
        if len(self._recent) > 4096:
            del self._recent[:2048]
        now = time.monotonic()
        if seconds > self.alarm * self.budget_s and now - self._last_alarm >= 1.0:
            self._last_alarm = now
            self.alarms += 1
            return True
        return False

    def summary(self) -> dict[str, float]:
        recent = np.asarray(self._recent) if self._recent else np.zeros(1)
        return {
            "count": self.count,
            "over_budget": self.over_budget,
            "p50_ms": round(float(np.percentile(recent, 50)) * 1e3, 2),
            "p99_ms": round(float(np.percentile(recent, 99)) * 1e3, 2),
            "max_ms": round(self.max_s * 1e3, 2),
        }
