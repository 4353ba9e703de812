"""``coopsar demo`` (the runner and everything it needs are imported inside the handler)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from coopsar.cli.main import CommandLine
    from coopsar.demo.runner import DemoConfig

MISSIONS = {"mapping": ("mapping",), "delivery": ("delivery",), "both": ("mapping", "delivery")}


def _config(args: argparse.Namespace) -> DemoConfig:
    """The run the flags ask for.

    Raises:
        ValueError: for a bad fault or mission spec (the message names the flag).
    """
    from coopsar.demo.faults import parse_fault, parse_link_outage, parse_missions, parse_server_kill
    from coopsar.demo.runner import DemoConfig

    if args.missions and args.mission:
        raise ValueError("give --mission or --missions, not both")
    missions = parse_missions(args.missions) if args.missions else MISSIONS[args.mission or "both"]
    fault = replace(parse_fault(args.kill_agent), mission=missions[0], index=0) if args.kill_agent else None
    return DemoConfig(
        scenario=args.scenario,
        uavs=args.uavs,
        missions=missions,
        speed=args.speed,
        policy=args.policy,
        allocator=args.allocator,
        headless=args.headless,
        run_dir=args.run_dir,
        mission_timeout_s=args.timeout,
        fault=fault,
        server_kills=(parse_server_kill(args.kill_server, args.restart_pause),) if args.kill_server else (),
        link_outages=tuple(parse_link_outage(x) for x in args.link_outage or ()),
        quiet=args.json,
        extra_vehicle_args=("--firmware", args.autopilot),
    )


def _failed(args: argparse.Namespace, reason: str) -> int:
    """A run that never started: the reason on stderr, and with --json a report that says so."""
    print(f"demo failed: {reason}", file=sys.stderr)
    if getattr(args, "json", False):
        print(json.dumps({"ok": False, "failure": reason, "missions": []}))
    return 1


def _demo(args: argparse.Namespace) -> int:
    from coopsar.demo.report import format_report
    from coopsar.demo.runner import Demo, DemoError

    try:
        demo = Demo(_config(args), out=(lambda s: print(s, file=sys.stderr, flush=True)) if args.json else None)
    except (DemoError, ValueError) as exc:
        return _failed(args, str(exc))
    try:
        report = demo.run()
        if report.failure:
            print(f"demo failed: {report.failure}", file=sys.stderr)
        print(json.dumps(report.to_json(), default=str) if args.json else format_report(report), flush=True)
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # Demo.run ignores a second Ctrl-C
    return 0 if report.ok else 1


def _bench_soak(args: argparse.Namespace) -> int:
    from coopsar.demo.runner import DemoError
    from coopsar.demo.soak import SoakConfig, render, run

    try:
        cfg = SoakConfig(
            scenario=args.scenario,
            speed=args.speed,
            policy=args.policy,
            run_dir=args.run_dir,
            mission_timeout_s=args.timeout,
        )
        result = run(cfg)
    except (DemoError, ValueError) as exc:
        return _failed(args, str(exc))
    print(json.dumps(result, default=str) if args.json else render(result))
    return 0 if result["verdict"]["ok"] else 1


def register(cli: CommandLine) -> None:
    p = cli.command(
        "demo",
        "fly the full system in simulation: GCS + per-UAV SITL vehicle and agent, then a mission report",
        _demo,
    )
    p.add_argument("--scenario", default="sapience", help="shipped scenario (sapience, demo) or a file")
    p.add_argument("--uavs", type=int, default=None, help="how many of the scenario's UAVs fly (default all)")
    p.add_argument("--mission", choices=sorted(MISSIONS), default=None, help="missions to run (default both)")
    p.add_argument(
        "--missions",
        default=None,
        metavar="M1,M2,...",
        help="scenario missions to run one after the other, e.g. mapping,mapping,delivery (instead of --mission)",
    )
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed factor (default 1 = real time)")
    p.add_argument(
        "--policy",
        choices=["learned", "apf", "auto"],
        default="learned",
        help="agents' guidance: the shipped learned policy (default), the APF controller, or auto",
    )
    p.add_argument("--allocator", default=None, help="task allocator (default: the server's, auto)")
    p.add_argument("--headless", action="store_true", help="no browser; exit when the missions end")
    p.add_argument("--run-dir", type=Path, default=None, help="logs, database and maps (default runs/demo/<time>)")
    p.add_argument("--timeout", type=float, default=1200.0, help="mission time limit, mission seconds")
    p.add_argument(
        "--kill-agent", default=None, metavar="UAV[@TASKS]", help="fault test: kill UAV's agent in the first mission"
    )
    p.add_argument(
        "--kill-server",
        default=None,
        metavar="T",
        help="fault test: SIGKILL the ground station T mission seconds into the first mission, then restart it",
    )
    p.add_argument(
        "--restart-pause",
        type=float,
        default=3.0,
        help="wall seconds between --kill-server and the restart (default 3)",
    )
    p.add_argument(
        "--link-outage",
        action="append",
        metavar="UAV@T:D",
        help="fault test: silence UAV's drone link for D mission seconds from T (repeatable; via a loopback relay)",
    )
    p.add_argument(
        "--autopilot",
        choices=["px4", "ardupilot"],
        default="px4",
        help="the SITL vehicles' firmware profile (the agents learn it from the heartbeat; default px4)",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")

    k = cli.subcommand(
        "bench",
        "soak",
        "a scripted day of operations: 6 missions back to back with an agent kill, a server restart,"
        " a link outage and a graph edit; per-mission figures",
        _bench_soak,
    )
    k.add_argument("--scenario", default="sapience", help="scenario (default sapience)")
    k.add_argument("--policy", choices=["learned", "apf", "auto"], default="learned", help="agents' guidance")
    k.add_argument("--speed", type=float, default=1.0, help="simulation speed factor (default 1)")
    k.add_argument("--run-dir", type=Path, default=None, help="logs of the run (default runs/bench/soak/<time>)")
    k.add_argument("--timeout", type=float, default=900.0, help="each mission's time limit, mission seconds")
    k.add_argument("--json", action="store_true", help="print one JSON object")
