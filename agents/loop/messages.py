"""The ground station's messages, handled strictly in the order they came, and task requests.

Missions in sequence: the first assignment of a new mission (another ``mission_id``) starts
a fresh mission onboard: the altitude filter forgets the levels of the last one (keeping
the floor the UAV stands on), and the stall and blocked-edge bookkeeping (keyed on
assignment ids, which every mission numbers from 1) is cleared.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel

from agents.loop.failsafe import HELD_BY_MODE
from agents.loop.state import Job, Phase
from agents.path import PathFollower, Waypoint
from coopsar import protocol as P

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class GroundMessages:
    """Turns each server message into the loop's next job, hold, landing or request."""

    def __init__(self, loop: OnboardLoop) -> None:
        self.loop = loop
        self.request_id = 0
        self.outstanding_request: int | None = None
        self.requested_at = -math.inf

    def handle(self, msg: BaseModel) -> None:
        lp = self.loop
        hover, landing = lp.phases.hover, lp.phases.landing
        t = lp.now
        if isinstance(msg, P.Welcome):
            lp.events("connected", t, mission=msg.mission_id, state=msg.mission_state)
            handed_back = lp.failsafe.recover() if lp.failsafe.action is not None else None
            if lp.failsafe.action is None and lp.hold_reason == "link lost":
                hover.resume()
            self.outstanding_request = None
            lp.next_request_t = t
            if msg.node and lp.node is None:
                lp.node = msg.node
            offered = msg.assignment
            if (
                offered is not None
                and offered.assignment_id != handed_back
                and (lp.job is None or lp.job.assignment_id != offered.assignment_id)
            ):
                self.accept_assignment(offered, resume=True)
        elif isinstance(msg, P.Assignment):
            self.outstanding_request = None
            if lp.job is not None and lp.job.assignment_id == msg.assignment_id:
                return  # the server repeating the assignment already being flown
            self.accept_assignment(msg)
        elif isinstance(msg, P.ReturnHome):
            self.outstanding_request = None
            if lp.job is not None and lp.job.assignment_id == msg.assignment_id:
                return
            ret = P.Assignment(
                assignment_id=msg.assignment_id,
                mission_id=lp.job_mission or "",
                kind="return",
                path=msg.path,
                speed=msg.speed,
                on_arrival="finish",
            )
            self.accept_assignment(ret)
        elif isinstance(msg, P.Idle):
            self.outstanding_request = None
            lp.next_request_t = t + msg.retry_after_s
            if lp.phase in (Phase.FLY, Phase.TAKEOFF) and lp.job is None:
                hover.enter("idle")
        elif isinstance(msg, P.Hold):
            lp.events("hold", t, reason=msg.reason, node=msg.node)
            if lp.phase in (Phase.FLY, Phase.TAKEOFF, Phase.HOVER):
                hover.enter(msg.reason)
            elif lp.phase == Phase.GROUND and lp.job is not None:
                lp.job.start_at = math.inf
                lp.hold_reason = msg.reason
        elif isinstance(msg, P.Resume):
            lp.events("resume", t, reason=msg.reason)
            if lp.phase == Phase.GROUND and lp.job is not None:
                lp.job.start_at = t
                lp.hold_reason = None
            else:
                hover.resume()
        elif isinstance(msg, P.Land):
            lp.events("land_command", t, reason=msg.reason, sync_id=msg.sync_id, issued_at=msg.issued_at)
            landing.begin(
                surface_z=msg.landing_height,
                duration_s=msg.duration_s,
                assignment_id=msg.assignment_id if msg.assignment_id is not None else self._job_id(),
                node=msg.node or lp.node,
            )
        elif isinstance(msg, P.Abort):
            lp.events("abort", t, reason=msg.reason)
            lp.job = None
            if msg.land and lp.phase not in (Phase.GROUND, Phase.LANDED):
                landing.begin(None, None, None, lp.node)
            elif lp.phase in (Phase.FLY, Phase.TAKEOFF):
                hover.enter("abort")
        elif isinstance(msg, P.MissionComplete):
            lp.mission_done = True
            self.outstanding_request = None
            lp.events("mission_complete", t, mission=msg.mission_id, reason=msg.reason)
            lp.next_request_t = t + 2.0
            if lp.job is None and lp.phase in (Phase.HOVER, Phase.FLY, Phase.TAKEOFF):
                landing.begin(None, None, None, lp.node, finish=True)
        elif isinstance(msg, P.Error):
            self.outstanding_request = None
            if msg.code == "no_mission":
                lp.next_request_t = t + 2.0
            else:
                lp.events("server_error", t, code=msg.code, message=msg.message)
                lp.next_request_t = t + lp.cfg.request_retry_s

    def request_task(self, t: float) -> None:
        """Ask the server for a task, unless a request is outstanding or it is too soon.

        The server answers every request, but an answer can be lost (a reply sent as the link
        dropped, a ground station that restarted between the two): a request unanswered for
        ``request_timeout_s`` is given up with a ``request_unanswered`` event and asked again,
        so that a lost reply never grounds the UAV for the rest of the mission.
        """
        lp = self.loop
        if not lp.link.connected:
            return
        if self.outstanding_request is not None:
            if t - self.requested_at < lp.cfg.request_timeout_s:
                return
            lp.events("request_unanswered", t, request_id=self.outstanding_request, waited_s=t - self.requested_at)
            self.outstanding_request = None
        elif t < lp.next_request_t:
            return
        self.request_id += 1
        self.outstanding_request = self.request_id
        self.requested_at = t
        lp.link.send(P.TaskRequest(request_id=self.request_id, node=lp.node))
        lp.next_request_t = t + lp.cfg.request_retry_s

    def _job_id(self) -> int | None:
        job = self.loop.job
        return job.assignment_id if job is not None else None

    def accept_assignment(self, a: P.Assignment, resume: bool = False) -> None:
        """Make ``a`` the job; ``resume``: the welcome's assignment, flown on from the nearest node."""
        lp = self.loop
        t = lp.now
        if a.mission_id and a.mission_id != lp.job_mission:
            self._new_mission(a.mission_id)
        points = [Waypoint(p.node, p.position) for p in a.path]
        start_index = 1
        if resume and lp.est is not None and len(points) > 1:
            d = [np.linalg.norm(np.array(p.position[:2]) - lp.est.position[:2]) for p in points]
            start_index = max(1, int(np.argmin(d)))
        elif lp.est is not None and len(points) > 1:
            # Away from path[0] (a re-plan after a blocked edge: the UAV is part-way along
            # it; or landed there by its failsafe): fly back to path[0] first, along the edge
            # it came by, not a new straight line to path[1] that the graph never checked.
            off = float(np.linalg.norm(np.array(points[0].position[:2]) - lp.est.position[:2]))
            if off > 2.5 * lp.cfg.follow.pass_radius:
                start_index = 0
        follower = PathFollower(
            points, lp.cfg.follow, start_index=start_index, fly_through=a.kind == "task" and a.on_arrival == "none"
        )
        lp.job_mission = a.mission_id
        lp.mission_done = False
        lp.job = Job(
            assignment_id=a.assignment_id,
            kind=a.kind,
            task=a.task,
            follower=follower,
            on_arrival=a.on_arrival,
            land_duration_s=a.land_duration_s,
            landing_height=a.landing_height,
            start_at=t + a.start_delay_s,
            start_position=None if lp.est is None else lp.est.position.copy(),
        )
        lp.events(
            "assignment",
            t,
            assignment=a.assignment_id,
            kind=a.kind,
            task=a.task,
            path=[p.node for p in a.path],
            on_arrival=a.on_arrival,
            start_delay_s=a.start_delay_s,
        )
        if lp.cruise_z is None or a.path:
            lp.cruise_z = float(a.path[min(start_index, len(a.path) - 1)].position[2])
        if lp.phase == Phase.HOVER and lp.hold_reason == HELD_BY_MODE:
            # somebody else holds the autopilot (a pilot, its own link-loss failsafe): the new
            # job waits for offboard like the old one did, it does not fly against the mode
            return
        lp.hold_reason = None
        if lp.phase in (Phase.FLY, Phase.HOVER):
            lp.phase = Phase.FLY if a.start_delay_s <= 0 else Phase.HOVER
            if lp.phase == Phase.HOVER:
                lp.hold_reason = "start delay"
                lp.phases.hover.set_point()

    def _new_mission(self, mission_id: str) -> None:
        """The first assignment of another mission: forget what belonged to the last one."""
        lp = self.loop
        previous = lp.job_mission
        lp.job_mission = mission_id
        lp.edges.reset()
        lp.phases.fly.reset_progress()
        lp.mission_done = False
        reset = getattr(lp.altitude, "reset", None)
        if previous is not None and reset is not None and lp.est is not None:
            # Keep the floor under the UAV (and its z); forget the last mission's levels.
            reset(lp.est.floor_z, float(lp.est.position[2]))
        lp.events("new_mission", lp.now, mission=mission_id, previous=previous, node=lp.node)
