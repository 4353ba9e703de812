"""On the ground: ask for a task; when one is assigned and its start time has come, take off."""

from __future__ import annotations

from agents.autopilot import Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Phase


class GroundPhase(PhaseBase):
    """Disarmed on the floor (before the first task, after a mission, after a failsafe landing)."""

    phase = Phase.GROUND

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        if lp.job is not None:
            if t >= lp.job.start_at:
                z = float(lp.job.follower.points[0].position[2])
                lp.phases.takeoff.begin(z, then=self.begin_job)
            return
        lp.messages.request_task(t)

    def begin_job(self) -> None:
        """After the take-off: fly the job (or wait out its start delay hovering, or ask for one)."""
        lp = self.loop
        if lp.job is None:
            lp.messages.request_task(lp.now)
            return
        if lp.now < lp.job.start_at:
            lp.hold_reason = "start delay"
            return
        lp.phase = Phase.FLY
