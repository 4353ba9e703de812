"""Hovering: hold a point (a ground ``hold``, a start delay, waiting for a task or for ``ready``)."""

from __future__ import annotations

import numpy as np

from agents.autopilot import Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Phase


class HoverPhase(PhaseBase):
    """Position hold at :attr:`OnboardLoop.hover_at`, for the reason in :attr:`OnboardLoop.hold_reason`."""

    phase = Phase.HOVER

    def enter(self, reason: str) -> None:
        """Hover where the UAV is (at the cruise height when near it), for ``reason``."""
        lp = self.loop
        lp.ledge_hold = False  # set again by the next flown command
        if lp.phase != Phase.HOVER:
            lp.resume_phase = lp.phase if lp.phase in (Phase.FLY, Phase.TAKEOFF) else Phase.FLY
            lp.phase = Phase.HOVER
            self.set_point()
        lp.hold_reason = reason

    def set_point(self) -> None:
        """Hold here, at the cruise height if it is within 0.5 m."""
        lp = self.loop
        lp.hover_at = lp.est.position.copy()
        if lp.cruise_z is not None and abs(lp.cruise_z - lp.hover_at[2]) < 0.5:
            lp.hover_at[2] = lp.cruise_z

    def resume(self) -> None:
        """The reason to hover is gone: fly the job on, or ask for a task."""
        lp = self.loop
        if lp.phase != Phase.HOVER:
            return
        lp.hold_reason = None
        if lp.job is not None and not lp.job.arrived:
            lp.phase = Phase.FLY
        elif lp.job is None:
            lp.next_request_t = lp.now
            lp.messages.request_task(lp.now)

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        if lp.hold_reason == "start delay" and lp.job is not None and t >= lp.job.start_at:
            lp.hold_reason = None
            lp.phase = Phase.FLY
            return
        if lp.hold_reason == "awaiting task" or (lp.job is None and lp.hold_reason in (None, "idle")):
            lp.messages.request_task(t)
        if lp.hold_reason is None and lp.job is not None and not lp.job.arrived:
            lp.phase = Phase.FLY
            return
        p = lp.est.position
        vz = float(np.clip(lp.cfg.hover_gain * (lp.hover_at[2] - p[2]), -0.3, 0.3))
        lp.command_world(lp.hold_xy(lp.hover_at), vz, 0.0)
