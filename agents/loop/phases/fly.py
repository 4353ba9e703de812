"""Following a path: the policy (or the tracker) flies the assignment node by node.

The policy and the tracker aim at a pursuit point on the current edge (``lookahead``), so a
UAV pushed off the edge is pulled back onto the segment the graph checked. Near a node
(``approach_radius``), for climbs over ``climb_first_dz`` and after ``stall_s`` without
progress the loop flies straight at the node instead of the policy (:meth:`FlyPhase._track`);
the safety layer's braking, emergency back-off and ledge rule apply either way. Nodes are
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
from agents.path import Waypoint
from agents.safety import depth_obstacle_points, floor_footprint
from agents.sensors import resize_depth
from coopsar import protocol as P
from coopsar.guidance_io import normalise_depth, normalise_scan, state_vector

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class FlyPhase(PhaseBase):
    """Fly :attr:`OnboardLoop.job`'s path; count the ticks the policy steered and the tracker flew."""

    phase = Phase.FLY

    def __init__(self, loop: OnboardLoop) -> None:
        super().__init__(loop)
        self.prev_action = np.zeros(3)
        self.policy_ticks = 0
        self.track_ticks = 0
        self._next_trace = 0.0
        self._progress_key: tuple[int, int] | None = None
        self._best_dist = math.inf
        self._best_t = 0.0
        self._stalled_key: tuple[int, int] | None = None

    @property
    def policy_share(self) -> float:
        """Share of path-following ticks the policy steered (the rest the tracker flew)."""
        return round(self.policy_ticks / max(1, self.policy_ticks + self.track_ticks), 3)

    def reset_progress(self) -> None:
        """Forget the stall bookkeeping (keyed on assignment ids, which every mission restarts)."""
        self._progress_key, self._stalled_key, self._best_dist = None, None, math.inf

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
        if self._progress_key != key or dist < self._best_dist - lp.cfg.stall_progress_m:
            self._progress_key, self._best_dist, self._best_t = key, dist, t
        if t - self._best_t > lp.cfg.stall_s:
            self._stalled_key = key
        if self._watch_edge(job, pos, target, t):
            return
        stalled = self._stalled_key == key
        aim = job.follower.carrot(pos, lp.cfg.lookahead, start=job.start_position)
        if dist < lp.cfg.approach_radius or stalled or target[2] - pos[2] > lp.cfg.climb_first_dz:
            self._track(aim, job.follower.stop_distance(pos), "stalled" if stalled else "approach")
        else:
            self._steer(aim if lp.cfg.policy_goal == "carrot" else target, job.follower.stop_distance(pos))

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

    def _track(self, target: NDArray[np.float64], stop_distance: float, why: str) -> None:
        """Fly straight at ``target`` (a graph node: free space, edges clear by construction).

        Used for the last metre to a node, for big climbs (climbing first: the policy,
        limited to 0.3 m/s vertically, would fly into the step), and when the policy has made no progress for
        ``stall_s`` (the APF-style repulsion can balance the attraction to a goal near a
        wall). The safety layer's brake, emergency back-off and ledge rule still apply.
        """
        lp = self.loop
        e, f = lp.est, lp.frame
        d = target - e.position
        horiz = float(np.linalg.norm(d[:2]))
        speed = min(lp.cfg.track_speed, lp.cfg.track_gain * max(stop_distance, horiz))
        v_xy = d[:2] / horiz * speed if horiz > 1e-6 else np.zeros(2)
        vz = float(np.clip(lp.cfg.hover_gain * d[2], -lp.safety.config.vz_max, lp.safety.config.vz_max))
        if d[2] > lp.cfg.climb_first_dz:
            v_xy = v_xy * 0.25  # climb first, then go; descents go first (the ledge rule holds z)
        heading = math.atan2(d[1], d[0]) if horiz > 0.3 else e.yaw
        err = math.atan2(math.sin(heading - e.yaw), math.cos(heading - e.yaw))
        yaw_rate = float(np.clip(1.5 * err, -lp.safety.config.yaw_rate_max, lp.safety.config.yaw_rate_max))
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        body = np.array([c * v_xy[0] + s * v_xy[1], -s * v_xy[0] + c * v_xy[1], vz])
        # The same brake and emergency back-off as the policy's commands: the closing parts
        # go, the line along the edge stays (a doorway is flown through, not backed out of).
        body, avoided = lp.safety.avoid(body, f.scan, self._obstacle_points())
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

    def _steer(self, target: NDArray[np.float64], stop_distance: float) -> None:
        lp = self.loop
        f, e = lp.frame, lp.est
        depth = f.depth if lp.depth_shape is None else resize_depth(f.depth, lp.depth_shape)
        depth_n = normalise_depth(depth)[None]
        scan_n = normalise_scan(f.scan)
        state = state_vector(e.position, e.yaw, target, e.floor_z, self.prev_action)
        action = np.asarray(lp.policy.act(depth_n, scan_n, state), dtype=np.float64)
        self.prev_action = np.clip(action, -1.0, 1.0)
        cmd = lp.safety.apply(action, f.scan, stop_distance, self._footprint(), self._obstacle_points())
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
