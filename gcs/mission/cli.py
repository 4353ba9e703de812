"""``coopsar bench mapping``: the mapping mission's cooperative speed-up (:mod:`gcs.mission.speedup`).

Registration imports nothing heavy; the handler imports the demo runner and the solver.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from coopsar.cli.main import CommandLine


def _bench_mapping(args: argparse.Namespace) -> int:
    from coopsar.demo.runner import DemoError
    from gcs.mission.speedup import render, run

    try:
        result = run(tuple(args.scenario), args.policy, args.speed, args.allocator, args.run_dir)
    except (DemoError, ValueError) as exc:
        print(f"bench mapping failed: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result, default=str) if args.json else render(result))
    return 0


def register(cli: CommandLine) -> None:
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
