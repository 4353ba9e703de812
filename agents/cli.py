"""``coopsar agent``: run the onboard agent of one UAV (heavy imports inside the handler)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from typing import TYPE_CHECKING

from coopsar import heap
from coopsar.threads import use_threads

if TYPE_CHECKING:
    from agents.link import GcsLink
    from coopsar.cli.main import CommandLine


def _policy(args: argparse.Namespace) -> tuple[object, tuple[int, int] | None, str]:
    """The guidance policy named by ``--policy``, the depth size it needs, and its description."""
    from agents.guidance.policy import ApfPolicy, GuidancePolicy

    if args.policy == "apf":
        return ApfPolicy(), None, "apf"

    # One thread: a 2.4 ms forward pass gains nothing from more, and spinning intra-op
    # threads stall the 10 Hz loop when the vehicle, server and peers share the cores.
    use_threads(1)
    try:
        policy = GuidancePolicy.load(args.weights)
    except (FileNotFoundError, ValueError) as exc:
        if args.policy == "learned":
            raise SystemExit(f"error: cannot load the learned guidance policy: {exc} (use --policy apf)") from None
        print(f"agent: learned policy unavailable ({exc}); flying the APF controller", file=sys.stderr)
        return ApfPolicy(), None, "apf (fallback)"
    return policy, policy.depth_shape, f"learned ({args.weights or 'shipped weights'})"


def _run(args: argparse.Namespace) -> int:
    from agents.altitude import AltitudeFilter
    from agents.autopilot import Autopilot, AutopilotConfig, AutopilotError
    from agents.blocked import BlockedConfig
    from agents.link import GcsLink, LinkConfig
    from agents.loop import EventLog, LoopConfig, OnboardLoop
    from agents.safety import SafetyConfig, SafetyLayer
    from agents.sensors import SimSensorSource

    logging.basicConfig(level=getattr(logging, args.log_level.upper()), format="%(asctime)s %(levelname)s %(message)s")
    if args.speed <= 0:
        print(f"error: --speed must be positive, got {args.speed}", file=sys.stderr)
        return 2
    if args.sensors is None:
        print(
            "error: --sensors is required: the built-in sensor source is the simulator's channel (host:port); "
            "a real airframe needs a driver implementing agents.sensors.SensorSource",
            file=sys.stderr,
        )
        return 2
    token = args.token if args.token is not None else os.environ.get("COOPSAR_UAV_TOKEN", "")
    policy, depth_shape, policy_name = _policy(args)
    events = EventLog(args.uav)
    try:
        sensors = SimSensorSource(args.sensors, connect_timeout_s=args.connect_timeout)
    except (ConnectionError, ValueError) as exc:
        print(f"error: sensor channel: {exc}", file=sys.stderr)
        return 1
    from coopsar.mavsign import resolve_key

    try:
        key = resolve_key(key_file=args.mavlink_key_file, unsigned=args.mavlink_unsigned)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # A tick that stalls (a loaded machine) must not leave the vehicle flying its last command blind.
    ap = Autopilot(
        AutopilotConfig(address=args.mavlink, time_scale=args.speed, signing_key=key, setpoint_max_age_s=0.4)
    )
    link = GcsLink(LinkConfig(url=args.gcs, uav_id=args.uav, token=token, agent=f"coopsar-agent/{policy_name}"))
    try:
        try:
            ap.connect(timeout_s=args.connect_timeout)
        except AutopilotError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        first = sensors.read(args.connect_timeout)
        if first is None:
            print(f"error: no sensor frame from {args.sensors} within {args.connect_timeout} s", file=sys.stderr)
            return 1
        home_floor = args.home_floor_z if args.home_floor_z is not None else first.slam_pose[2]
        altitude = AltitudeFilter(home_floor_z=home_floor)
        link.start()
        cfg = LoopConfig(
            uav_id=args.uav,
            rate_hz=args.rate,
            time_scale=args.speed,
            link_loss_timeout_s=args.link_loss_timeout,
            link_loss_action=args.link_loss_action,
            max_run_s=args.max_time,
            trace_hz=args.trace_hz,
            # The learned policy was trained on goals metres away: it pursues a point 3 m
            # along the edge (still pulled back onto the edge, unlike aiming at the node).
            lookahead=1.0 if policy_name.startswith("apf") else 3.0,
            blocked=BlockedConfig(after_s=args.blocked_after),
        )
        safety = SafetyLayer(SafetyConfig(min_floor_clearance=args.floor_clearance, radius=args.radius))
        loop = OnboardLoop(cfg, ap, link, sensors, policy, safety, altitude, events, depth_shape)
        events("agent_start", first.t, policy=policy_name, mavlink=args.mavlink, gcs=args.gcs, firmware=ap.firmware)

        def _stop(_signum: int, _frame: object) -> None:
            loop.stop()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        heap.settle()  # torch and the policy stay for the flight: keep them out of the collector's passes
        loop.run()
        _drain(link, args.drain_timeout)
        events("summary", loop.now, **loop.summary())
        return 0
    finally:
        link.close()
        ap.close()
        sensors.close()


def _bench_gaps(args: argparse.Namespace) -> int:
    import json

    from agents.bench_gaps import GapConfig, format_table, run_sweep

    try:
        widths = tuple(float(w) for w in args.widths.split(","))
        cfg = GapConfig(
            kinds=tuple(args.kinds.split(",")),
            widths=widths,
            runs=args.runs,
            time_limit_s=args.time_limit,
            policy=args.policy,
            weights=args.weights,
            radius=args.radius,
            seed=args.seed,
        )
    except ValueError as exc:
        print(f"coopsar bench gaps: {exc}", file=sys.stderr)
        return 2
    result = run_sweep(cfg, progress=not args.json)
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def register(cli: CommandLine) -> None:
    b = cli.subcommand(
        "bench",
        "gaps",
        "narrowest door and aisle the deployed stack (policy + safety layer + path follower) passes, in the simulator",
        _bench_gaps,
    )
    b.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    b.add_argument("--kinds", default="door,aisle", help="gap kinds, comma-separated (default %(default)s)")
    b.add_argument(
        "--widths",
        default=",".join(f"{0.95 + 0.05 * i:.2f}" for i in range(10)),
        help="gap widths in metres, comma-separated (default 0.95..1.40 in 0.05 steps)",
    )
    b.add_argument("--runs", type=int, default=10, help="runs per kind and width (default %(default)s)")
    b.add_argument("--time-limit", type=float, default=40.0, help="vehicle seconds per run (default %(default)s)")
    b.add_argument("--policy", choices=["learned", "apf"], default="learned", help="guidance (default learned)")
    b.add_argument("--weights", default=None, help="learned-policy weights (default: the shipped ones)")
    b.add_argument("--radius", type=float, default=0.4, help="UAV collision radius, m (default %(default)s)")
    b.add_argument("--seed", type=int, default=0, help="base seed (default %(default)s)")

    p = cli.command("agent", "run the onboard agent of one UAV (autopilot + GCS link + guidance)", _run)
    p.add_argument("--uav", required=True, help="UAV id in the server's scenario")
    p.add_argument("--gcs", required=True, help="ground-station drone link, e.g. ws://127.0.0.1:8000/ws/uav")
    p.add_argument("--mavlink", required=True, help="autopilot address (pymavlink form), e.g. udpin:127.0.0.1:14540")
    p.add_argument(
        "--mavlink-key-file",
        default=None,
        help="MAVLink signing key file shared with the vehicle (default $COOPSAR_MAVLINK_KEY_FILE or "
        "runs/gcs/data/mavlink.key, created if missing; or set COOPSAR_MAVLINK_SIGNING_KEY)",
    )
    p.add_argument("--mavlink-unsigned", action="store_true", help="talk unsigned MAVLink to the autopilot")
    p.add_argument("--sensors", default=None, help="simulator sensor channel host:port")
    p.add_argument("--token", default=None, help="drone-link token (default: $COOPSAR_UAV_TOKEN)")
    p.add_argument(
        "--policy",
        choices=["learned", "apf", "auto"],
        default="auto",
        help="guidance: the learned TD3 actor, the APF controller, or learned if its weights load (default)",
    )
    p.add_argument("--weights", default=None, help="guidance weights file (default: the shipped ones)")
    p.add_argument("--speed", type=float, default=1.0, help="vehicle seconds per wall second (match the SITL)")
    p.add_argument("--rate", type=float, default=15.0, help="control rate, Hz of vehicle time (default 15)")
    p.add_argument(
        "--drain-timeout",
        type=float,
        default=1.5,
        help="wall seconds to wait at exit for the acks of scans still in flight (default 1.5)",
    )
    p.add_argument("--link-loss-timeout", type=float, default=20.0, help="seconds of lost link before the failsafe")
    p.add_argument("--link-loss-action", choices=["rtl", "land"], default="rtl", help="failsafe action (default rtl)")
    p.add_argument(
        "--blocked-after",
        type=float,
        default=10.0,
        help="seconds flying one edge without progress before reporting it blocked (default 10)",
    )
    p.add_argument("--home-floor-z", type=float, default=None, help="world z of the take-off floor (default: SLAM z)")
    p.add_argument(
        "--floor-clearance",
        type=float,
        default=0.6,
        help="no descent with the floor closer than this, m (default 0.6: the 0.4 m airframe radius + margin)",
    )
    p.add_argument(
        "--radius",
        type=float,
        default=0.4,
        help="airframe collision radius, m: the safety layer's stop and back-off ranges derive from it (default 0.4)",
    )
    p.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for autopilot and sensors")
    p.add_argument("--max-time", type=float, default=None, help="stop after this many vehicle seconds")
    p.add_argument("--trace-hz", type=float, default=0.0, help="rate of trace events while flying (0: off)")
    p.add_argument("--log-level", default="warning", help="python log level (default warning)")


def _drain(link: GcsLink, timeout_s: float) -> None:
    """At exit, wait up to ``timeout_s`` for the acks of the scans still in flight.

    The loop has stopped, so no new scan is buffered; what the server stored in the last
    moments is then acknowledged (and counted in the exit summary) rather than left
    "stored but never acknowledged" in the books. Only while connected: a dead link would
    only make the exit slower.
    """
    deadline = time.monotonic() + max(0.0, timeout_s)
    while link.connected and link.pending_scans and time.monotonic() < deadline:
        time.sleep(0.05)
