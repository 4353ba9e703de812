"""The onboard loop's behaviour settings (:class:`LoopConfig`), one documented dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from agents.blocked import BlockedConfig
from agents.path import FollowConfig
from coopsar.depthcloud import DepthPointsConfig


@dataclass(frozen=True)
class LoopConfig:
    """Onboard behaviour.

    Attributes:
        uav_id: this UAV's id.
        rate_hz: control rate in vehicle time (the paper's loop ran at 14-20 Hz).
        time_scale: vehicle seconds per wall second (a SITL run faster than real time).
        takeoff_speed: climb rate while taking off, m/s (PX4 MPC_TKO_SPEED defaults to 1.5; the
            0.3 m/s vertical limit is the guidance policy's, not the take-off's).
        land_time_s: every landing descends from hover to the surface in this time (clipped
            to ``land_speed_range``), so two UAVs told to land at the same instant touch
            down together whatever their height.
        land_speed_range: slowest and fastest descent, m/s.
        hover_gain: position-hold gain while hovering, 1/s.
        hover_speed: fastest correction while hovering, m/s.
        telemetry_hz: telemetry rate (vehicle time).
        scan_hz: rate of LiDAR sweeps sent for the map (vehicle time).
        scan_max_points: sweeps are thinned to at most this many points.
        lidar_offset: the 3-D LiDAR's position in the body frame (FLU), metres. Drivers give
            sweeps in the sensor frame; they are sent in the body frame the map expects
            (the SITL's VLP-16 sits 0.1 m above the vehicle centre).
        request_retry_s: re-ask for a task this often while none is assigned.
        request_timeout_s: a task request unanswered this long (vehicle time) is asked again.
        link_loss_timeout_s: link down this long (vehicle time) triggers the failsafe.
        link_loss_action: ``rtl`` (back along the flown nodes, land at home) or ``land``.
        sensor_timeout_s: no sensor frame this long while flying: hover on the autopilot.
        follow: node reach tolerances.
        max_run_s: stop the loop after this long (vehicle time); ``None`` runs until stopped.
        trace_hz: rate of ``trace`` events (pose, target, action, command) while following a path; 0: off.
        turn_rate: yaw rate of the turn in place that starts an edge the UAV does not face
            (:meth:`agents.loop.phases.fly.FlyPhase._turn`), rad/s: about 100 deg/s, inside
            the SITL's 2 rad/s command limit and PX4's ``MC_YAWRATE_MAX`` (200 deg/s). The
            policy's own yaw rate is 1 rad/s (``SafetyConfig.yaw_rate_max``), and it turned
            a reversal nearly in place in 3.5 to 4 s.
        approach_radius: inside this horizontal distance of the target node the loop flies
            straight at it (see :meth:`agents.loop.phases.fly.FlyPhase._track`), metres.
        stall_s: the policy getting no ``stall_progress_m`` closer to the node for this long
            hands over to straight tracking until the node is reached, seconds.
        stall_progress_m: progress that counts, metres.
        track_climb_dz: a node more than this above is approached by the tracker, which climbs
            along the edge (the policy, limited to 0.3 m/s vertically, would fall below a steep
            edge and into the step it climbs), metres.
        edge_climb_margin: the UAV never climbs more than this above the current edge's height
            at its projection (:class:`agents.path.EdgeHeight`): no onboard sensor looks up, so
            a ceiling over the edge is known only as far as the graph's check of the straight
            edge goes; a few centimetres of tracking error, inside the 0.075 m beyond the
            radius that scenario validation warns an edge to keep
            (:func:`coopsar.validation.passable_clearance`), metres. A UAV above that height
            (lagging on a descent, held by the ledge rule) is not pushed down, only not raised.
        slow_speed: the policy closing on the node slower than this over ``stall_s`` while it
            faces its aim (within 45 degrees) hands the edge over to straight tracking: the
            learned policy creeps at about 0.25 m/s between parallel walls (its teacher weighs
            a wall beside it as one ahead), which the safety layer's brake, acting only along
            each obstacle's normal, does not need; m/s (half of ``track_speed``).
        track_speed: cruise speed while tracking, m/s.
        track_gain: tracking speed per metre of remaining stop distance, 1/s.
        lookahead: the policy and the tracker aim this far along the current graph edge
            past the UAV's projection on it (pure pursuit), metres.
        policy_goal: the goal the policy sees: the pursuit point (``carrot``, which pulls a
            UAV that drifted off the edge back onto it) or the target node itself (``node``:
            a UAV off the edge flies a new straight line that the graph never checked; the
            learned policy flew one into a low box this way). The agent gives the learned
            policy a 3 m ``lookahead``, since it was trained on goals metres away.
        footprint_radius: radius of the floor patch under the airframe the ledge rule looks at, metres.
        down_hfov_deg, down_vfov_deg: the downward camera's field of view (D455: 87 x 58 degrees).
        depth_hfov_deg, depth_vfov_deg: the forward depth camera's field of view, for the
            braking rule's obstacle points and the depth stream (D455: 87 x 58 degrees).
        depth_stream: the depth-camera points sent to the ground station for the search
            (:mod:`coopsar.depthcloud`: range, thinning, mount offset, ``rate_hz``; 0 Hz:
            off); its field of view is ``depth_hfov_deg`` / ``depth_vfov_deg``.
        blocked: when an edge without progress is reported blocked (:mod:`agents.blocked`).
        health_min_s: at most one ``health`` message this often, seconds (vehicle time).
        guided_takeoff_timeout_s: ArduPilot: vehicle seconds the NAV_TAKEOFF may take
            before a ``takeoff_slow`` event reports it (the loop keeps waiting).
        ledge_z_tolerance: while the ledge rule forbids descending, a node this far below
            the UAV (and within its horizontal radius) counts as reached, metres: a UAV that
            may not descend to the planned height must not stall over the node until the
            edge is reported blocked. Each such node raises a ``descent_blocked`` event.
        max_lag_s: the safety layer brakes for commands up to this much later than the
            control rate (:meth:`agents.safety.SafetyLayer.set_lag`), seconds: the agent's
            setpoint stream hovers once a setpoint is 0.4 s old, so a later tick costs no
            more travel than that.
        lag_decay: how fast the lag the brakes assume falls back after a late tick, seconds
            of lag per second of vehicle time (0.2: 2 s after a 0.4 s gap).
        offboard_gap_s: the autopilot leaving offboard after a setpoint-stream gap longer
            than this is its offboard-loss failsafe, which the loop undoes (re-enters offboard);
            without such a gap the mode change is somebody else's (see
            :meth:`agents.loop.failsafe.Failsafe.watch_mode`), seconds (PX4's COM_OF_LOSS_T is
            0.5 s on our SITL, 1 s by default).
        frame_period_s: the sensor frame interval the loop expects (the SITL's 10 Hz), s; a
            longer interval between the frames it processes is lag.
    """

    uav_id: str
    rate_hz: float = 15.0
    time_scale: float = 1.0
    takeoff_speed: float = 0.8
    land_time_s: float = 4.0
    land_speed_range: tuple[float, float] = (0.1, 0.5)
    hover_gain: float = 1.0
    hover_speed: float = 0.3
    telemetry_hz: float = 5.0
    scan_hz: float = 2.0
    scan_max_points: int = 4000
    lidar_offset: tuple[float, float, float] = (0.0, 0.0, 0.1)
    request_retry_s: float = 1.0
    request_timeout_s: float = 5.0
    link_loss_timeout_s: float = 20.0
    link_loss_action: Literal["rtl", "land"] = "rtl"
    sensor_timeout_s: float = 1.0
    follow: FollowConfig = field(default_factory=FollowConfig)
    max_run_s: float | None = None
    trace_hz: float = 0.0
    turn_rate: float = 1.8
    approach_radius: float = 0.8
    stall_s: float = 4.0
    stall_progress_m: float = 0.3
    track_climb_dz: float = 0.5
    edge_climb_margin: float = 0.05
    slow_speed: float = 0.3
    track_speed: float = 0.6
    track_gain: float = 0.8
    lookahead: float = 1.0
    policy_goal: Literal["carrot", "node"] = "carrot"
    footprint_radius: float = 0.5
    down_hfov_deg: float = 87.0
    down_vfov_deg: float = 58.0
    depth_hfov_deg: float = 87.0
    depth_vfov_deg: float = 58.0
    depth_stream: DepthPointsConfig = field(default_factory=DepthPointsConfig)
    blocked: BlockedConfig = field(default_factory=BlockedConfig)
    health_min_s: float = 1.0
    guided_takeoff_timeout_s: float = 30.0
    ledge_z_tolerance: float = 0.5
    max_lag_s: float = 0.4
    lag_decay: float = 0.2
    frame_period_s: float = 0.1
    offboard_gap_s: float = 0.4

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 100.0:
            raise ValueError(f"rate_hz must be in [1, 100], got {self.rate_hz}")
        if self.time_scale <= 0.0:
            raise ValueError(f"time_scale must be positive, got {self.time_scale}")
        if not self.ledge_z_tolerance >= 0.0:
            raise ValueError(f"ledge_z_tolerance must be >= 0, got {self.ledge_z_tolerance}")
        if not self.guided_takeoff_timeout_s > 0.0:
            raise ValueError(f"guided_takeoff_timeout_s must be positive, got {self.guided_takeoff_timeout_s}")
        if self.link_loss_action not in ("rtl", "land"):
            raise ValueError(f"link_loss_action must be 'rtl' or 'land', got {self.link_loss_action!r}")
