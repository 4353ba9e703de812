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
        default="apf",
        help="agents' guidance (default apf: the shipped learned weights crashed in the demo's runs)",
    )
    p.add_argument("--allocator", default=None, help="task allocator (default: the server's, GAT)")
    p.add_argument("--headless", action="store_true", help="no browser; exit when the missions end")
    p.add_argument("--run-dir", type=Path, default=None, help="logs, database and maps (default runs/demo/<time>)")
    p.add_argument("--timeout", type=float, default=1200.0, help="mission time limit, mission seconds")
    p.add_argument("--kill-agent", default=None, metavar="UAV[@TASKS]", help="fault test: kill UAV's agent mid-mission")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
