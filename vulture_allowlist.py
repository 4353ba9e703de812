"""Names vulture reports as unused that are used, read by `vulture` in `make test`.

Each group says why the names are used though nothing in our code reads them. A name that
is really unused does not belong here: delete the code instead.
"""

# ruff: noqa: B018
# Vulture reads this file as source: each line below "uses" one name.

_ = object()

# Fields of records that leave the process whole: dataclasses and pydantic models turned
# into JSON (``asdict``, ``model_dump``), a benchmark's report, a REST response, a status.
_.runs_detail  # agents/bench_gaps.py: the benchmark's JSON
_.p95_ms  # agents/guidance/bench_policy.py: the benchmark's JSON
_.disconnects  # agents/link.py: LinkStats, reported through asdict
_.scans_queued  # agents/link.py
_.scans_renumbered  # agents/link.py
_.scans_retried  # agents/link.py
_.reports_sent  # agents/link.py
_.messages_sent  # agents/link.py
_.messages_received  # agents/link.py
_.incomplete  # agents/sensors.py: a frame record's flag, logged
_.server_time  # coopsar/protocol.py: a wire message field
_.ErrorCode  # coopsar/protocol.py: the wire schema's error codes (a Literal type)
_.completeness_upward  # gcs/mapping/accuracy.py: merge.json's accuracy block
_.prior_rot_err_deg  # gcs/mapping/bench.py: the benchmark's JSON
_.prior_trans_err_m  # gcs/mapping/bench.py
_.rmse_m  # gcs/mapping/bench.py
_.plan_statuses  # web/bench.py: the benchmark's JSON
_.total_points  # web/scene/proxy.py: ReplayOut, a REST response
_.markers  # web/scene/proxy.py: ReplayOut
_.live_clouds_switch  # web/scene/proxy.py: ReplayOut
_.plan_waited_p50_s  # web/bench.py
_.scene_msg_s  # web/bench.py
_.first_plan_ms  # web/routes/planner.py: a REST response field
_.acked_at  # web/schemas.py: REST response fields (alerts, UAVs, return-all)
_.acked_by  # web/schemas.py
_.ack_note  # web/schemas.py
_.altitude_m  # web/schemas.py
_.mission_paused  # web/schemas.py
_.correction_tilt_deg  # gcs/mapping/merge.py: merge.json's pair record
_.source_points  # gcs/mapping/merge.py
_.target_points  # gcs/mapping/merge.py
_.first_seen  # gcs/mavlink_ground.py: the vehicle status of /api/mavlink
_.last_seen  # gcs/mavlink_ground.py
_.vehicle_type  # gcs/mavlink_ground.py
_.published  # gcs/mission/events.py: an event record's flag
_.flown_max_m  # gcs/mission/speedup.py: the benchmark's JSON (SpeedupRun.__dict__)
_.last_outcome  # gcs/allocation/auto.py: the last planner outcome, for callers and tests
_.waited_s  # gcs/allocation/planner.py: PlanOutcome field
_.mass  # sim/dynamics.py: QuadrotorParams, the documented vehicle
_.offered_msg_s  # web/bench.py: the benchmark's JSON
_.sent_msg_s  # web/bench.py
_.held_ratio  # web/bench.py
_.requests  # web/bench.py
_.p50_ms  # web/bench.py
_.max_ms  # web/bench.py
_.assign_requests  # web/bench.py
_.assign_p50_ms  # web/bench.py
_.assign_p99_ms  # web/bench.py
_.missions_completed  # web/bench.py
_.link_errors  # web/bench.py
_.server_handling_ms  # web/bench.py
_.latencies_ms  # web/bench.py
_.scan_duplicates  # web/fleet.py: the fleet's counters in its report
_.active_mission  # web/schemas.py: REST response fields
_.uavs_connected  # web/schemas.py
_.protocol_version  # web/schemas.py
_.event_counts  # web/schemas.py
_.total_travelled_m  # web/schemas.py
_.makespan_m  # web/schemas.py
_.telemetry_age_s  # web/schemas.py
_.sent_to  # web/schemas.py

# Attributes set on, or hooks called by, third-party objects.
_.WIRE_PROTOCOL_VERSION  # agents/autopilot.py, gcs/...: pymavlink's parser
_.first_byte  # pymavlink's parser
_.buf_index  # pymavlink's parser (gcs/mavlink_ground.py, sim/sitl/link.py)
_.expected_length  # pymavlink's parser
_.have_prefix_error  # pymavlink's parser
_.bad_frames  # sim/sitl/link.py: pymavlink's parser counter
_.sign_outgoing  # coopsar/mavsign.py: pymavlink's signing state
_.check_signature  # coopsar/mavsign.py: pymavlink's signing state
_.first_solution_strategy  # gcs/allocation/reference.py: OR-Tools search parameters
_.local_search_metaheuristic  # OR-Tools search parameters
_.guided_local_search_lambda_coefficient  # OR-Tools search parameters
_.action_space  # sim/envs: gymnasium's env attribute
_.close_extras  # sim/envs/batched.py: gymnasium VectorEnv.close() calls it
_.install_signal_handlers  # web/server.py: uvicorn's server hook
_.should_exit  # web/server.py: uvicorn's server flag
_.expand_by_default  # web/scene/panels.py: viser GUI folder option
_.wxyz  # web/scene/uav_view.py: viser scene node pose
_.disabled  # web/scene/replay_view.py: a viser GUI control's state, sent to the client
_.websocket_path  # web/scene/proxy.py: a route's path parameter
_.daemon_threads  # tests/demo/test_relay.py: socketserver option
_.__getattr__  # agents/altitude/__init__.py: module-level lazy attribute hook (PEP 562)

# Protocol constants kept as the table they belong to (PX4 custom modes).
_.MAIN_MANUAL  # sim/sitl/modes.py
_.MAIN_ALTCTL
_.MAIN_ACRO
_.MAIN_STABILIZED
_.SUB_AUTO_READY
_.SUB_AUTO_MISSION
_.ARDU_STABILIZE

# Imported for its side effect: the benchmark pays scipy's import before timing.
_.scipy  # gcs/mapping/bench.py

# Unused in the code, kept as documented API.
_.decide_async  # gcs/allocation/auto.py: the awaitable decision docs/ARCHITECTURE.md names
_.add_to_viser  # gcs/mapping/export.py: documented placement of a map cloud in viser
_.from_nodes  # sim/envs/config.py: GoalSequence from node ids, beside RandomGoals and GraphWalk
_.extent  # gcs/search/detect.py: the seen size of a detection, for diagnosis (docs: Search)
_.on_final_map  # web/routes/targets.py: a response field of TargetOut
_.reviewed_by  # web/routes/targets.py: a response field of TargetOut

# Not reviewed here: in modules that concurrent work (issue 26's onboard-loop split, the
# scene UI) is rewriting; to be deleted or kept by that work.
_.q_mean  # agents/guidance/td3.py
_.TEACHERS  # agents/guidance/teacher.py
_.resume_phase  # agents/loop.py
_.mission_done  # agents/loop.py
_._request_sent_t  # agents/loop.py
_.remaining_length  # agents/path.py
_.limit_closing_velocity  # agents/safety.py
_.NODE_SELECTED  # web/scene/colors.py
_.aborted  # tests/gcs/mission/scripted.py
