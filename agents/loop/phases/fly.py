"""Following a path: the policy (or the tracker) flies the assignment node by node.

The policy and the tracker aim at a pursuit point on the current edge (``lookahead``), so a
UAV pushed off the edge is pulled back onto the segment the graph checked. Near a node
(``approach_radius``), for climbs over ``track_climb_dz``, after ``stall_s`` without
progress and after ``stall_s`` of progress slower than ``slow_speed`` the loop flies
straight along the edge instead of the policy (:meth:`FlyPhase._track`); the safety layer's
braking, emergency back-off and ledge rule apply either way, and neither climbs above the
edge's height (:func:`edge_climb_cap`: nothing onboard sees a ceiling). An edge the UAV
does not face when it starts flying it (a reversal at a pass-through node, a corner, the
first edge after take-off) begins with a turn in place at ``turn_rate``
(:meth:`FlyPhase._turn`). Nodes are
reported ``reached`` one by one; at the goal the assignment's ``on_arrival`` runs. An edge
flown without progress for ``blocked.after_s`` is reported blocked (:mod:`agents.blocked`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from agents.autopilot import Telemetry
from agents.loop.phases.base import PhaseBase
from agents.loop.state import Job, Phase
from agents.path import EdgeHeight, Waypoint
from agents.safety import depth_obstacle_points, floor_footprint
from agents.sensors import resize_depth
from coopsar import protocol as P
from coopsar.frames import world_to_body
from coopsar.guidance_io import heading_error, normalise_depth, normalise_scan, state_vector

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop

#: The tracker flies a climbing edge no faster than lets the edge's climb take this share of
#: the vertical limit; the rest closes a lag below the edge.
CLIMB_HEADROOM = 0.8
#: The policy counts as facing its aim (the slow rule measures it) within this heading error, radians.
FACING = math.radians(45.0)
#: A turn in place at the start of an edge ends within this heading error of the aim, radians.
TURNED = math.radians(15.0)
#: Yaw rate per radian of heading error in the turn in place, 1/s (capped at ``turn_rate``).
TURN_GAIN = 2.5

ProgressKey = tuple[int, int]


def edge_climb_cap(z: float, v_xy: NDArray[np.float64], edge: EdgeHeight, margin: float, gain: float) -> float:
    """The fastest climb (m/s, >= 0) that keeps the UAV at most ``margin`` above ``edge``.

    The graph guarantees the straight edge clear by the airframe's radius and nothing more,
    and no onboard sensor looks up: climbing above the edge (climbing first under a slab,
    or a policy that climbs ahead of a gently rising edge) can touch a ceiling no sensor
    sees. The cap follows the edge's climb at the UAV's horizontal velocity ``v_xy`` (world,
    m/s) along it, plus a ``gain`` pull up to ``margin`` above it; it is never negative, so a
    UAV already higher (lagging on a descent, held by the ledge rule) is not pushed down.
    The safety layer applies it (:meth:`agents.safety.SafetyLayer.avoid`), so its brake
    keeps to it as well.
    """
    along = max(0.0, float(np.dot(v_xy, edge.direction)))
    return max(0.0, edge.grade * along + gain * (edge.z + margin - z))


class FlyPhase(PhaseBase):
    """Fly :attr:`OnboardLoop.job`'s path; count the ticks the policy steered and the tracker flew."""

    phase = Phase.FLY

    def __init__(self, loop: OnboardLoop) -> None:
        super().__init__(loop)
        self.prev_action = np.zeros(3)
        self.policy_ticks = 0
        self.track_ticks = 0
        self._next_trace = 0.0
        self._progress_key: ProgressKey | None = None
        self._best_dist = math.inf
        self._best_t = 0.0
        self._window: tuple[ProgressKey, float, float] | None = None  # key, t, distance at its start
        self._handover: tuple[ProgressKey, str] | None = None  # the edge handed to the tracker, and why
        self._turn_key: ProgressKey | None = None  # the last edge whose start was checked for a turn
        self._turn_at: NDArray[np.float64] | None = None  # where the turn in place holds, while it runs

    @property
    def policy_share(self) -> float:
        """Share of path-following ticks the policy steered (the rest the tracker flew)."""
        return round(self.policy_ticks / max(1, self.policy_ticks + self.track_ticks), 3)

    def reset_progress(self) -> None:
        """Forget the stall bookkeeping (keyed on assignment ids, which every mission restarts)."""
        self._progress_key, self._handover, self._window, self._best_dist = None, None, None, math.inf
        self._turn_key, self._turn_at = None, None

    def tick(self, tel: Telemetry, t: float) -> None:
        lp = self.loop
        job = lp.job
        if job is None:
            lp.phases.hover.enter("no task")
            return
        if t < job.start_at:
            lp.phases.hover.enter("start delay")
            return
        pos = lp.est.position
        held = job.follower.target_position()[2] if lp.ledge_hold else None
        for wp in job.follower.update(pos, lp.cfg.ledge_z_tolerance if lp.ledge_hold else None):
            if held is not None and pos[2] - float(held) > job.follower.config.z_tolerance:
                # The floor seen below says why: a ledge under the footprint, or a floor nearer
                # than the clearance (then the filter's z is what disagrees with the plan).
                fp = self._footprint()
                floor = round(float(np.min(fp)), 3) if fp is not None and fp.size else None
                dz = round(float(pos[2] - held), 3)
                lp.events("descent_blocked", lp.now, node=wp.node, z=round(float(pos[2]), 3), dz=dz, floor_m=floor)
            self._reached(job, wp)
            held = None
        if job.follower.done:
            self._arrive(job)
            return
        target = job.follower.target_position()
        key = (job.assignment_id, job.follower.index)
        dist = float(np.linalg.norm(target[:2] - pos[:2]))
        aim = job.follower.carrot(pos, lp.cfg.lookahead, start=job.start_position)
        climb = target[2] - pos[2] > lp.cfg.track_climb_dz
        tracked = "approach" if dist < lp.cfg.approach_radius else "climb" if climb else None
        turning = self._turning(key, aim, tracked is None)
        why = None if turning else self._watch_progress(key, dist, t, tracked is None and self._facing(aim)) or tracked
        if self._watch_edge(job, pos, target, t):
            return
        edge = job.follower.edge_at(pos, start=job.start_position)
        v_xy = np.nan_to_num(np.asarray(tel.velocity[:2], dtype=np.float64))  # none yet: no feed-forward
        cap = edge_climb_cap(float(pos[2]), v_xy, edge, lp.cfg.edge_climb_margin, lp.cfg.hover_gain)
        if turning:
            self._turn(aim)
        elif why is not None:
            self._track(aim, job.follower.stop_distance(pos), edge.grade, cap, why)
        else:
            self._steer(aim if lp.cfg.policy_goal == "carrot" else target, job.follower.stop_distance(pos), cap)

    def _watch_progress(self, key: ProgressKey, dist: float, t: float, facing: bool) -> str | None:
        """Why the edge ``key`` is handed to the tracker (``stalled``, ``slow``), or None.

        Stalled: no ``stall_progress_m`` closer to the node for ``stall_s`` (the APF-style
        repulsion can balance the attraction to a goal near a wall). Slow: less than
        ``slow_speed`` of progress over a ``stall_s`` window the policy spent facing its aim
        (turning toward a new edge is not slowness). Either holds until the node is reached.
        """
        cfg = self.loop.cfg
        if self._handover is not None and self._handover[0] != key:
            self._handover = None
        if self._progress_key != key or dist < self._best_dist - cfg.stall_progress_m:
            self._progress_key, self._best_dist, self._best_t = key, dist, t
        if t - self._best_t > cfg.stall_s:
            self._handover = (key, "stalled")
        if self._window is None or self._window[0] != key or not facing:
            self._window = (key, t, dist)
        elif t - self._window[1] >= cfg.stall_s:
            if self._window[2] - dist < cfg.slow_speed * (t - self._window[1]) and self._handover is None:
                self._handover = (key, "slow")
            self._window = (key, t, dist)
        return None if self._handover is None else self._handover[1]

    def _turning(self, key: ProgressKey, aim: NDArray[np.float64], may_turn: bool) -> bool:
        """Whether this tick belongs to the turn in place that starts edge ``key``.

        The turn starts on an edge's first tick when ``may_turn`` (the policy would steer:
        the tracker flies the last metre to a node and the big climbs in any heading) and
        the UAV heads more than :data:`FACING` away from its aim; it lasts until the heading
        is within :data:`TURNED`. Only an edge's start turns: a policy swerving off its aim
        mid-edge (around an obstacle) keeps flying. The stall rule does not run meanwhile
        (:meth:`_watch_progress` starts its clock on the first tick after): turning is no stall.
        """
        lp = self.loop
        if self._turn_key != key:
            self._turn_key = key
            start = may_turn and lp.cfg.turn_rate > 0.0 and self._heading_error(aim) > FACING
            self._turn_at = lp.est.position.copy() if start else None
        elif self._turn_at is not None and self._heading_error(aim) <= TURNED:
            self._turn_at = None
        return self._turn_at is not None

    def _turn(self, aim: NDArray[np.float64]) -> None:
        """Yaw toward ``aim`` at up to ``turn_rate``, holding the point where the turn began.

        The learned policy turns toward an aim behind it at its own 1 rad/s while barely
        moving, and a reversal at a pass-through node cost 3.5 to 4 s of a 2 to 6 s leg.
        Turning in place first keeps the forward depth camera on the direction of travel
        (flying toward an aim behind the nose would be blind to what is below the scan
        plane). The safety layer's emergency back-off still applies.
        """
        lp = self.loop
        e = lp.est
        assert self._turn_at is not None
        yaw_rate = float(np.clip(TURN_GAIN * self._heading_offset(aim), -lp.cfg.turn_rate, lp.cfg.turn_rate))
        v_xy = lp.hold_xy(self._turn_at)
        vz = float(np.clip(lp.cfg.hover_gain * (self._turn_at[2] - e.position[2]), -0.3, 0.3))
        body = world_to_body((v_xy[0], v_xy[1], vz), e.yaw)
        body, avoided = lp.safety.avoid(body, lp.frame.scan, self._obstacle_points(), None)
        if "emergency" in avoided:
            yaw_rate = 0.0
        lp.ledge_hold = False
        self.track_ticks += 1
        fwd, left, up = (float(v) for v in body)
        lp.command_body(fwd, left, up, yaw_rate)
        self._maybe_trace(aim, None, (fwd, left, up, yaw_rate), ["turn", *avoided])

    def _heading_offset(self, aim: NDArray[np.float64]) -> float:
        """Signed heading error to ``aim``, radians in ``[-pi, pi)``, CCW positive (0 on it)."""
        e = self.loop.est
        d = aim[:2] - e.position[:2]
        if float(np.hypot(d[0], d[1])) < 1e-6:
            return 0.0
        return float(heading_error(e.position, e.yaw, aim))

    def _heading_error(self, aim: NDArray[np.float64]) -> float:
        """Absolute heading error to ``aim``, radians (0 on it)."""
        return abs(self._heading_offset(aim))

    def _facing(self, aim: NDArray[np.float64]) -> bool:
        """The UAV heads within :data:`FACING` of ``aim`` (or is on it)."""
        return self._heading_error(aim) <= FACING

    def _watch_edge(self, job: Job, pos: NDArray[np.float64], target: NDArray[np.float64], t: float) -> bool:
        """Report the current edge blocked after ``blocked.after_s`` without progress; True when it was."""
        lp = self.loop
        f = job.follower
        i = f.index
        if job.assignment_id < 0 or not 0 < i < len(f.points):
            return False
        key = (lp.job_mission or "", job.assignment_id, i)
        hit = lp.edges.update(key, f.points[i - 1].node, f.points[i].node, pos, target, t)
        if hit is None:
            return False
        lp.blocked_reports += 1
        position = (float(pos[0]), float(pos[1]), float(pos[2]))
        lp.link.send(
            P.Blocked(
                assignment_id=job.assignment_id,
                from_node=hit.from_node,
                to_node=hit.to_node,
                position=position,
                stalled_s=hit.stalled_s,
            )
        )
        lp.events("blocked", t, assignment=job.assignment_id, a=hit.from_node, b=hit.to_node, stalled_s=hit.stalled_s)
        # Hover and wait for the re-plan the server pushes; ask for it if none comes.
        lp.job = None
        lp.phases.hover.enter("awaiting task")
        lp.next_request_t = t + 2.0
        return True

    def _track(
        self, target: NDArray[np.float64], stop_distance: float, grade: float, climb_cap: float, why: str
    ) -> None:
        """Fly straight at ``target`` (the pursuit point on the edge: edges clear by construction).

        Used for the last metre to a node, for big climbs (the policy, limited to 0.3 m/s
        vertically, would fall below a steep edge into the step it climbs), and when the
        policy stalls or is slow (:meth:`_watch_progress`). A climbing edge (``grade``, rise per
        horizontal metre) is flown along, not climbed first: the horizontal speed leaves the
        edge's climb within the vertical limit (:data:`CLIMB_HEADROOM`) and the climb stops
        at ``climb_cap`` (:func:`edge_climb_cap`); a slab overhead is no wall the scan or the
        depth camera sees.
        The safety layer's brake, emergency back-off and ledge rule still apply; descents go
        first (the ledge rule holds z).
        """
        lp = self.loop
        e, f = lp.est, lp.frame
        vz_max = lp.safety.config.vz_max
        d = target - e.position
        horiz = float(np.linalg.norm(d[:2]))
        speed = min(lp.cfg.track_speed, lp.cfg.track_gain * max(stop_distance, horiz))
        if grade > 0.0:
            speed = min(speed, CLIMB_HEADROOM * vz_max / grade)
        v_xy = d[:2] / horiz * speed if horiz > 1e-6 else np.zeros(2)
        vz = float(np.clip(lp.cfg.hover_gain * d[2], -vz_max, vz_max))
        heading = math.atan2(d[1], d[0]) if horiz > 0.3 else e.yaw
        err = math.atan2(math.sin(heading - e.yaw), math.cos(heading - e.yaw))
        yaw_rate = float(np.clip(1.5 * err, -lp.safety.config.yaw_rate_max, lp.safety.config.yaw_rate_max))
        body = world_to_body((v_xy[0], v_xy[1], vz), e.yaw)
        # The same brake and emergency back-off as the policy's commands: the closing parts
        # go, the line along the edge stays (a doorway is flown through, not backed out of).
        body, avoided = lp.safety.avoid(body, f.scan, self._obstacle_points(), climb_cap)
        fwd, left, vz = (float(v) for v in body)  # the limiter keeps |v_z| <= vz_max
        if "emergency" in avoided:
            yaw_rate = 0.0
        overrides = list(avoided)
        lp.ledge_hold = vz < 0.0 and (floor := self._footprint()) is not None and lp.safety.descent_blocked(floor)
        if lp.ledge_hold:
            vz = 0.0
            overrides.append("ledge")
        self.track_ticks += 1
        lp.command_body(fwd, left, vz, yaw_rate)
        self._maybe_trace(target, None, (fwd, left, vz, yaw_rate), [f"track:{why}", *overrides])

    def _maybe_trace(
        self,
        target: NDArray[np.float64],
        action: NDArray[np.float64] | None,
        cmd: tuple[float, float, float, float],
        overrides: list[str],
    ) -> None:
        lp = self.loop
        if lp.cfg.trace_hz <= 0 or lp.now < self._next_trace:
            return
        self._next_trace = lp.now + 1.0 / lp.cfg.trace_hz
        e, f = lp.est, lp.frame
        lp.events(
            "trace",
            lp.now,
            pos=[round(float(v), 3) for v in e.position],
            slam_z=round(float(f.slam_pose[2]), 3),
            yaw=round(e.yaw, 3),
            target=[round(float(v), 3) for v in target],
            action=None if action is None else [round(float(v), 3) for v in action],
            cmd=[round(float(v), 3) for v in cmd],
            overrides=overrides,
            scan_min=round(float(np.min(f.scan)), 3),
            # Cumulative link counters: the demo differences them per mission.
            scans_sent=lp.link.stats.scans_sent,
            scans_acked=lp.link.stats.scans_acked,
        )

    def _steer(self, target: NDArray[np.float64], stop_distance: float, climb_cap: float) -> None:
        """The policy's action through the safety layer, its climb capped at ``climb_cap``
        (:func:`edge_climb_cap`: the learned policy climbs toward a pursuit point metres ahead,
        faster than a gently rising edge, and under a slab nothing sees the ceiling)."""
        lp = self.loop
        f, e = lp.frame, lp.est
        depth = f.depth if lp.depth_shape is None else resize_depth(f.depth, lp.depth_shape)
        depth_n = normalise_depth(depth)[None]
        scan_n = normalise_scan(f.scan)
        state = state_vector(e.position, e.yaw, target, e.floor_z, self.prev_action)
        action = np.asarray(lp.policy.act(depth_n, scan_n, state), dtype=np.float64)
        self.prev_action = np.clip(action, -1.0, 1.0)
        cmd = lp.safety.apply(action, f.scan, stop_distance, self._footprint(), self._obstacle_points(), climb_cap)
        lp.ledge_hold = "ledge" in cmd.overrides
        lp.command_body(cmd.v_forward, cmd.v_left, cmd.v_z, cmd.yaw_rate)
        self.policy_ticks += 1
        self._maybe_trace(target, action, (cmd.v_forward, cmd.v_left, cmd.v_z, cmd.yaw_rate), list(cmd.overrides))

    def _obstacle_points(self) -> NDArray[np.float64] | None:
        """Forward depth-camera surface points (body frame) for the safety layer's braking rule."""
        lp = self.loop
        d = lp.frame.depth
        brake_range = lp.safety.config.brake_range
        if d is None or np.ndim(d) != 2 or brake_range <= 0.0:
            return None
        return depth_obstacle_points(d, lp.cfg.depth_hfov_deg, lp.cfg.depth_vfov_deg, max_range=brake_range)

    def _footprint(self) -> NDArray[np.float64] | None:
        """Floor ranges under the airframe only (:func:`agents.safety.floor_footprint`), for the ledge rule."""
        lp = self.loop
        d = lp.frame.down_depth
        if d is None or d.ndim != 2:
            return None
        f = lp.frame
        return floor_footprint(
            d, lp.cfg.footprint_radius, lp.cfg.down_hfov_deg, lp.cfg.down_vfov_deg, (f.roll, f.pitch)
        )

    def _reached(self, job: Job, wp: Waypoint) -> None:
        lp = self.loop
        if wp.node is not None:
            lp.node = wp.node
        if wp.node is not None and job.assignment_id >= 0:
            lp.link.send(P.Reached(assignment_id=job.assignment_id, node=wp.node))
        lp.breadcrumb.append(wp)
        lp.events("reached", lp.now, assignment=job.assignment_id, node=wp.node)

    def _arrive(self, job: Job) -> None:
        """At the goal: run the assignment's ``on_arrival``."""
        lp = self.loop
        t = lp.now
        goal = job.follower.goal
        lp.events("arrived", t, assignment=job.assignment_id, node=goal.node, task=job.task, kind=job.kind)
        if job.task is not None and job.kind == "task":
            lp.tasks_done.append(job.task)
        lp.cruise_z = float(goal.position[2])
        if job.on_arrival == "none":
            lp.job = None
            lp.phases.hover.enter("awaiting task")
            lp.next_request_t = t
            lp.messages.request_task(t)
        elif job.on_arrival == "land":
            job.arrived = True
            lp.phases.landing.begin(job.landing_height, job.land_duration_s, job.assignment_id, goal.node)
        elif job.on_arrival == "ready":
            job.arrived = True
            lp.phases.hover.enter("ready")
            lp.link.send(P.Ready(assignment_id=job.assignment_id, node=goal.node or ""))
            lp.events("ready", t, assignment=job.assignment_id, node=goal.node)
        else:  # finish
            lp.job = None
            lp.phases.landing.begin(None, None, job.assignment_id, goal.node, finish=True)
