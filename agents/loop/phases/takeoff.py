"""Taking off: arm, enter offboard and climb to the cruise height, then hand over.

On PX4 (and the PX4-like SITL) the climb is flown with velocity setpoints. On ArduPilot
the take-off phase sends one NAV_TAKEOFF for the whole climb (ArduCopter ignores velocity on
the ground) and keeps ticking while the vehicle climbs, so the altitude filter keeps its
frames and the vehicle its vision pose (:meth:`TakeoffPhase._guided_climb`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from agents.autopilot import AutopilotError, Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Phase
from agents.path import Waypoint

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class TakeoffPhase(PhaseBase):
    """Climb to :attr:`target_z` (world, the altitude filter's frame); then call :attr:`after`."""

    phase = Phase.TAKEOFF

    def __init__(self, loop: OnboardLoop) -> None:
        super().__init__(loop)
        self.target_z = 0.0
        self.after: Callable[[], None] | None = None
        self._guided_at: float | None = None  # vehicle time of the NAV_TAKEOFF, while it climbs
        self._guided_due = False  # ArduPilot on the ground: NAV_TAKEOFF still to send

    def begin(self, z: float, then: Callable[[], None]) -> None:
        """Arm, enter offboard and climb to world altitude ``z``; then call ``then``."""
        lp = self.loop
        try:
            with lp.off_budget():
                if not lp.ap.telemetry().armed:
                    lp.ap.arm()
                if self._ardupilot:
                    lp.ap.start_offboard(takeoff=False)  # the take-off is flown across ticks (_guided_climb)
                else:
                    lp.ap.start_offboard()
        except AutopilotError as exc:
            lp.events("takeoff_failed", lp.now, error=str(exc))
            if lp.job is not None:
                lp.job.start_at = lp.now + 2.0
            return
        self.target_z = z
        self.after = then
        self._guided_due = self._ardupilot and lp.ap.telemetry().landed
        self._guided_at = None
        lp.phase = Phase.TAKEOFF
        lp.hover_at = lp.est.position.copy()
        lp.hover_at[2] = z
        if not lp.breadcrumb:
            lp.breadcrumb = [Waypoint(self._standing_on(), (float(lp.est.position[0]), float(lp.est.position[1]), z))]
        lp.events("takeoff", lp.now, target_z=round(z, 3))

    def _standing_on(self) -> str | None:
        """The node the take-off starts from: the job's first, when the UAV stands under it.

        The first crumb of a failsafe return: landing there the UAV is at that node again,
        which it tells the server when it hands its assignment back (``abandoned``).
        """
        lp = self.loop
        if lp.job is None or not lp.job.follower.points:
            return None
        first = lp.job.follower.points[0]
        off = math.hypot(first.position[0] - lp.est.position[0], first.position[1] - lp.est.position[1])
        return first.node if off <= 2.5 * lp.cfg.follow.pass_radius else None

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        if self._guided_climb(t):
            return
        p = lp.est.position
        dz = self.target_z - p[2]
        if abs(dz) < 0.1:
            lp.phase = Phase.HOVER
            lp.hold_reason = None
            lp.phases.hover.set_point()
            then, self.after = self.after, None
            lp.events("airborne", t, z=round(float(p[2]), 3))
            if then is not None:
                then()
            return
        vz = float(np.clip(1.5 * dz, -lp.cfg.takeoff_speed, lp.cfg.takeoff_speed))
        lp.command_world(lp.hold_xy(lp.hover_at), vz, 0.0)

    @property
    def _ardupilot(self) -> bool:
        """Whether the autopilot is ArduPilot (vehicles without a ``firmware`` are PX4-like)."""
        return getattr(self.loop.ap, "firmware", "px4") == "ardupilot"

    def _guided_climb(self, t: float) -> bool:
        """ArduPilot: take off with NAV_TAKEOFF, across ticks; True while it is not done.

        ArduCopter ignores velocity setpoints on the ground and flies its GUIDED take-off
        to the end before it takes them again (the SITL profile does the same), so the
        NAV_TAKEOFF asks for the whole climb to ``target_z`` (relative to the take-off
        point, both in the altitude filter's frame, which the vision pose feeds the
        vehicle). It is sent from a tick that has just fed that pose, and the loop keeps
        ticking while the vehicle climbs (filter updated, vision pose fed), so take-off
        target and completion are in the same frame: the frame the cruise height is in.
        """
        lp = self.loop
        if self._guided_due:
            self._guided_due = False
            alt = max(self.target_z - float(lp.est.position[2]), 0.1)
            try:
                lp.ap.takeoff(alt)
            except AutopilotError as exc:
                lp.events("takeoff_failed", lp.now, error=str(exc))
                return False  # velocity from here: ArduCopter ignores it until it flies
            self._guided_at = t
            lp.events("guided_takeoff", t, altitude=round(alt, 3))
        if self._guided_at is None:
            return False
        tel = lp.ap.telemetry()
        if tel.landed_state == "in_air" and t - self._guided_at > 0.5:
            self._guided_at = None
            return False
        if t - self._guided_at > lp.cfg.guided_takeoff_timeout_s:
            lp.events("takeoff_slow", t, after_s=round(t - self._guided_at, 1), state=tel.landed_state)
            self._guided_at = t  # report again after another timeout
        lp.command_world(lp.hold_xy(lp.hover_at), 0.0, 0.0)  # ignored until the take-off ends
        return True
