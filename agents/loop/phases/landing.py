"""Landing: descend in a fixed time to the floor the downward camera sees; touchdown is the land detector.

Every landing descends from hover to the surface in ``land_time_s`` (clipped to
``land_speed_range``), so UAVs told to land at once touch down together whatever their height.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agents.autopilot import AutopilotError, Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Landing, Phase

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class LandingPhase(PhaseBase):
    """The descent of :attr:`OnboardLoop.landing` and its touchdown."""

    phase = Phase.LANDING

    def __init__(self, loop: OnboardLoop) -> None:
        super().__init__(loop)
        self._resting_since: float | None = None

    def begin(
        self,
        surface_z: float | None,
        duration_s: float | None,
        assignment_id: int | None,
        node: str | None,
        finish: bool = False,
    ) -> None:
        """Land here; then take off again after ``duration_s``, or stay (``finish`` or no duration)."""
        lp = self.loop
        if lp.phase in (Phase.GROUND, Phase.LANDED):
            return
        p = lp.est.position
        # The descent profile uses the floor the downward camera sees (the server's
        # landing_height is only a hint); touchdown is the autopilot's land detector.
        height = max(0.0, float(p[2] - lp.est.floor_z))
        lo, hi = lp.cfg.land_speed_range
        speed = float(np.clip(height / lp.cfg.land_time_s, lo, hi))
        lp.landing = Landing(
            surface_z=surface_z,
            duration_s=None if finish else duration_s,
            then="stay" if finish or duration_s is None else "takeoff",
            assignment_id=assignment_id,
            node=node,
            speed=speed,
        )
        lp.phase = Phase.LANDING
        lp.hover_at = p.copy()
        lp.events("landing", lp.now, node=node, height=round(height, 3), speed=round(speed, 3))

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        lg = lp.landing
        height = float(lp.est.position[2] - lp.est.floor_z)
        resting = height < 0.03 and abs(float(tel.velocity[2])) < 0.03
        if resting and self._resting_since is None:
            self._resting_since = t
        elif not resting:
            self._resting_since = None
        if tel.landed or (self._resting_since is not None and t - self._resting_since > 1.0):
            self._resting_since = None
            self._touchdown(t)
            return
        lp.command_world(lp.hold_xy(lp.hover_at), -lg.speed, 0.0)

    def _touchdown(self, t: float) -> None:
        lp = self.loop
        lg = lp.landing
        lg.touchdown_t = t
        lp.ap.stream(False)
        try:
            with lp.off_budget():
                lp.ap.disarm()
        except AutopilotError as exc:
            lp.events("disarm_failed", t, error=str(exc))
        lp.events("landed", t, node=lg.node, assignment=lg.assignment_id)
        lp.phase = Phase.LANDED
        if lg.then == "stay":
            lp.phase = Phase.GROUND
            lp.landing = None
            lp.breadcrumb = []
            if lp.failsafe.action is not None:
                lp.events("failsafe_done", t, action=lp.failsafe.action)
            lp.next_request_t = t + lp.cfg.request_retry_s
