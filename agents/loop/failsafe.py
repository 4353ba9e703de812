"""The failsafe beside the phases: ground-link loss and autopilot-link loss.

Link-loss failsafe (like PX4's data-link loss): when the ground link drops the UAV hovers
where it is; if the link stays down ``link_loss_timeout_s`` it flies back along the nodes it
came through and lands at home (``link_loss_action="rtl"``) or lands where it is
(``"land"``). A link that returns before the timeout resumes the interrupted phase. A
link that returns after it (a ground-station restart that took longer) does not resume the
old leg, which starts where the UAV no longer is: the agent hands the assignment back
(:class:`coopsar.protocol.Abandoned`, :meth:`Failsafe.recover`) and flies whatever the
server plans from where it is now.

Autopilot loss: the autopilot's heartbeat stopped (``Autopilot.link_lost``): hover on
recorded setpoints, tell the server at once, re-enter offboard when it is back.

Offboard loss: the autopilot left offboard while the loop flies it (:meth:`Failsafe.watch_mode`).
After a gap in the setpoint stream longer than ``offboard_gap_s`` (a starved companion
computer; PX4's COM_OF_LOSS_T failsafe holds, then lands) the loop takes the vehicle back:
it re-enters offboard and flies on. Without such a gap somebody else changed the mode (a
pilot, QGroundControl, the ground station's MAVLink override): the loop does not fight it,
it holds its own job until the mode is offboard again. Both are counted in ``health``
(``offboard_losses``), an operator alert.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from agents.autopilot import AutopilotError, Telemetry
from agents.loop.state import Job, Phase
from agents.path import PathFollower, Waypoint
from coopsar import protocol as P

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop

#: Modes in which the autopilot follows the loop's setpoints (PX4, ArduPilot).
OFFBOARD_MODES = ("OFFBOARD", "GUIDED")
#: The hover reason while somebody else's mode change holds the loop's job.
HELD_BY_MODE = "autopilot left offboard"


class Failsafe:
    """Watches the ground link and the autopilot link once per tick; takes over when one is lost.

    Attributes:
        action: the failsafe that fired (``rtl`` or ``land``), ``None`` while none has
            (or since the link came back, :meth:`recover`).
        given_up: the server's assignment the failsafe dropped, until it is handed back.
        autopilot_lost: the autopilot's heartbeat is missing now.
        autopilot_losses: how often it went missing.
        offboard_losses: how often the autopilot left offboard while the loop flew it.
    """

    def __init__(self, loop: OnboardLoop) -> None:
        self.loop = loop
        self.action: str | None = None
        self.given_up: int | None = None
        self.link_down_since: float | None = None
        self.autopilot_lost = False
        self.autopilot_losses = 0
        self.offboard_losses = 0
        self._offboard_left: str | None = None  # the mode the autopilot went to, while it is out of offboard
        self._ever_connected = False

    def watch_link(self) -> None:
        """Hover when the ground link drops; fire the failsafe when it stays down."""
        lp = self.loop
        t = lp.now
        if lp.link.connected:
            self._ever_connected = True
            if self.link_down_since is not None:
                lp.events("link_restored", t, down_s=round(t - self.link_down_since, 3))
            self.link_down_since = None
            return
        if not self._ever_connected:
            return
        if self.link_down_since is None:
            self.link_down_since = t
            lp.events("link_lost", t, phase=lp.phase.value)
            if lp.phase in (Phase.FLY, Phase.TAKEOFF):
                lp.phases.hover.enter("link lost")
        elif (
            self.action is None
            and t - self.link_down_since > lp.cfg.link_loss_timeout_s
            and lp.phase in (Phase.FLY, Phase.HOVER, Phase.TAKEOFF)
        ):
            self.trigger(lp.cfg.link_loss_action)

    def watch_autopilot(self, tel: Telemetry) -> None:
        """The autopilot's heartbeat stopped (``Autopilot.link_lost``) or came back.

        Recovery: while it is lost the client sends the autopilot nothing (its own
        offboard-loss failsafe holds, then lands, as PX4 and ArduPilot do), the loop hovers on
        recorded setpoints only, and the server is told at once (``health`` with
        ``autopilot_lost``, an operator alert). When heartbeats return the loop re-enters
        offboard if the vehicle is still airborne and resumes what it was doing; a vehicle
        that landed meanwhile is left to the loop's landing logic.
        """
        lp = self.loop
        lost = bool(getattr(lp.ap, "link_lost", False))
        if lost == self.autopilot_lost:
            return
        self.autopilot_lost = lost
        t = lp.now
        if lost:
            self.autopilot_losses += 1
            lp.events("autopilot_lost", t, phase=lp.phase.value)
            if lp.phase in (Phase.FLY, Phase.TAKEOFF):
                lp.phases.hover.enter("autopilot lost")
        else:
            lp.events("autopilot_restored", t, phase=lp.phase.value, landed=bool(tel.landed))
            if not tel.landed and lp.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER):
                try:
                    with lp.off_budget():
                        lp.ap.start_offboard()
                except AutopilotError as exc:
                    lp.events("autopilot_error", t, error=str(exc))
                    return
                if lp.hold_reason == "autopilot lost":
                    lp.phases.hover.resume()
        lp.reports.maybe_health(t, force=True)

    def watch_mode(self, tel: Telemetry) -> None:
        """The autopilot left offboard (or came back to it) while the loop flies the vehicle."""
        lp = self.loop
        gap = lp.ap.take_stream_gap() if hasattr(lp.ap, "take_stream_gap") else 0.0
        offboard = tel.mode in OFFBOARD_MODES
        flying = lp.phase in (Phase.FLY, Phase.HOVER) and not tel.landed and not self.autopilot_lost
        if self._offboard_left is not None:
            if offboard:
                lp.events("offboard_restored", lp.now, was=self._offboard_left)
                self._offboard_left = None
                if lp.hold_reason == HELD_BY_MODE:
                    lp.phases.hover.resume()
            return
        if offboard or not flying:
            return
        self._offboard_left = tel.mode
        self.offboard_losses += 1
        ours = gap > lp.cfg.offboard_gap_s
        lp.events("offboard_lost", lp.now, mode=tel.mode, stream_gap_s=round(gap, 3), failsafe=ours)
        lp.reports.maybe_health(lp.now, force=True)
        if not ours:
            lp.phases.hover.enter(HELD_BY_MODE)  # somebody else's mode: hold the job, do not fight
            return
        try:
            with lp.off_budget():
                lp.ap.start_offboard()
        except AutopilotError as exc:
            lp.events("autopilot_error", lp.now, error=str(exc))
            lp.phases.hover.enter(HELD_BY_MODE)

    def trigger(self, action: str) -> None:
        """``land`` here, or ``rtl``: fly back along the nodes flown and land at home."""
        lp = self.loop
        self.action = action
        if lp.job is not None and lp.job.assignment_id >= 0:
            self.given_up = lp.job.assignment_id
        lp.events("failsafe", lp.now, action=action, assignment=self.given_up)
        lp.job = None
        if action == "land" or len(lp.breadcrumb) < 1:
            lp.phases.landing.begin(None, None, None, lp.node, finish=True)
            return
        back = list(reversed(lp.breadcrumb))
        here = Waypoint(None, tuple(float(v) for v in lp.est.position))
        follower = PathFollower([here, *back], lp.cfg.follow, start_index=1)
        lp.job = Job(-1, "return", None, follower, "finish", start_at=lp.now)
        lp.phase = Phase.FLY
        lp.hold_reason = None

    def recover(self) -> int | None:
        """The link is back after the failsafe fired: hand its assignment back, fly for the mission again.

        Sends :class:`~coopsar.protocol.Abandoned` (the server re-plans the task and this UAV
        from the node it is at or last passed), stops a failsafe return still under way
        (hovering for the new plan; a landing finishes, and the next assignment takes off
        from there), and re-arms the failsafe for the next loss.

        Returns:
            The assignment handed back (the welcome offers it again: it is not resumed), or None.
        """
        lp = self.loop
        action, self.action = self.action, None
        given_up, self.given_up = self.given_up, None
        landed = lp.phase in (Phase.GROUND, Phase.LANDED)
        if given_up is not None and lp.est is not None:
            position = tuple(float(v) for v in lp.est.position)
            lp.link.send(
                P.Abandoned(
                    assignment_id=given_up,
                    reason=f"link-loss failsafe ({action})",
                    node=lp.node,
                    position=position,
                    landed=landed,
                )
            )
        lp.events("failsafe_recovered", lp.now, action=action, assignment=given_up, node=lp.node, landed=landed)
        if lp.job is not None and lp.job.assignment_id < 0 and lp.phase in (Phase.FLY, Phase.HOVER):
            lp.job = None  # the failsafe's own return: the server plans the way on
            lp.phases.hover.enter("awaiting task")
        lp.next_request_t = lp.now
        return given_up
