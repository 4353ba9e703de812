"""``coopsar demo`` (the runner and everything it needs are imported inside the handler)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from coopsar.cli.main import CommandLine

MISSIONS = {"mapping": ("mapping",), "delivery": ("delivery",), "both": ("mapping", "delivery")}


def _demo(args: argparse.Namespace) -> int:
    from coopsar.demo.report import format_report
    from coopsar.demo.runner import Demo, DemoConfig, DemoError, parse_fault

    try:
        cfg = DemoConfig(
            scenario=args.scenario,
            uavs=args.uavs,
            missions=MISSIONS[args.mission],
            speed=args.speed,
            policy=args.policy,
            allocator=args.allocator,
            headless=args.headless,
            run_dir=args.run_dir,
            mission_timeout_s=args.timeout,
            fault=replace(parse_fault(args.kill_agent), mission=MISSIONS[args.mission][0]) if args.kill_agent else None,
            quiet=args.json,
        )
        demo = Demo(cfg, out=(lambda s: print(s, file=sys.stderr, flush=True)) if args.json else None)
        report = demo.run()
    except (DemoError, ValueError) as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.to_json(), default=str) if args.json else format_report(report))
    return 0 if report.ok else 1


def _bench_mapping(args: argparse.Namespace) -> int:
    from coopsar.demo.runner import DemoError
    from coopsar.demo.speedup import render, run

    try:
        result = run(tuple(args.scenario), args.policy, args.speed, args.allocator, args.run_dir)
    except (DemoError, ValueError) as exc:
        print(f"bench mapping failed: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result, default=str) if args.json else render(result))
    return 0


def register(cli: CommandLine) -> None:
    p = cli.command(
        "demo",
        "fly the full system in simulation: GCS + per-UAV SITL vehicle and agent, then a mission report",
        _demo,
    )
    p.add_argument("--scenario", default="sapience", help="shipped scenario (sapience, demo) or a file")
    p.add_argument("--uavs", type=int, default=None, help="how many of the scenario's UAVs fly (default all)")
    p.add_argument("--mission", choices=sorted(MISSIONS), default="both", help="missions to run (default both)")
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed factor (default 1 = real time)")
    p.add_argument(
        "--policy",
        choices=["learned", "apf", "auto"],
        default="learned",
        help="agents' guidance: the shipped learned policy (default), the APF controller, or auto",
    )
    p.add_argument("--allocator", default=None, help="task allocator (default: the server's, GAT)")
    p.add_argument("--headless", action="store_true", help="no browser; exit when the missions end")
    p.add_argument("--run-dir", type=Path, default=None, help="logs, database and maps (default runs/demo/<time>)")
    p.add_argument("--timeout", type=float, default=1200.0, help="mission time limit, mission seconds")
    p.add_argument("--kill-agent", default=None, metavar="UAV[@TASKS]", help="fault test: kill UAV's agent mid-mission")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")

    b = cli.subcommand(
        "bench",
        "mapping",
        "mapping time with one UAV against the whole team, full system, same code and speed",
        _bench_mapping,
    )
    b.add_argument("--scenario", nargs="+", default=["sapience", "demo"], help="scenarios (default sapience demo)")
    b.add_argument("--policy", choices=["learned", "apf", "auto"], default="learned", help="agents' guidance")
    b.add_argument("--speed", type=float, default=1.0, help="simulation speed factor (default 1)")
    b.add_argument("--allocator", default=None, help="task allocator (default: the server's)")
    b.add_argument("--run-dir", type=Path, default=Path("runs/bench/mapping"), help="logs of the runs")
    b.add_argument("--json", action="store_true", help="print one JSON object")
