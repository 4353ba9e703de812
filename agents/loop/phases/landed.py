"""Landed for a delivery: stand on the surface for the landing's duration, then take off again."""

from __future__ import annotations

from agents.autopilot import Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Phase
from coopsar import protocol as P


class LandedPhase(PhaseBase):
    """Disarmed on a delivery surface until :attr:`Landing.duration_s` has passed."""

    phase = Phase.LANDED

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        lg = lp.landing
        if lg is None:
            lp.phase = Phase.GROUND
            return
        if lg.duration_s is not None and t - lg.touchdown_t >= lg.duration_s:
            z = lp.cruise_z if lp.cruise_z is not None else lp.est.position[2] + 1.0

            def done() -> None:
                if lg.assignment_id is not None and lg.node is not None:
                    lp.link.send(P.ActionDone(assignment_id=lg.assignment_id, node=lg.node))
                    lp.events("action_done", lp.now, assignment=lg.assignment_id, node=lg.node)
                if lp.job is not None and lp.job.assignment_id == lg.assignment_id:
                    lp.job = None
                lp.landing = None
                lp.phases.hover.enter("awaiting task")
                # The server normally pushes the return leg on action_done; ask only if it does not.
                lp.next_request_t = lp.now + 2.0

            lp.phases.takeoff.begin(z, then=done)
