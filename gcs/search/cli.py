"""``coopsar eval targets``: score the search against a scenario's targets (simulated flight).

Registration stays light: the handler imports numpy, open3d and the simulator itself.
"""

from __future__ import annotations

import argparse
import json
import sys

from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "eval",
        "targets",
        "fly the simulated mapping mission, search it live and on the final map, score the targets found",
        _targets,
    )
    p.add_argument(
        "--scenario",
        action="append",
        help="shipped scenario name or JSON path (repeat for several; default: sapience)",
    )
    p.add_argument("--seed", type=int, default=0, help="seeds the sensor noise and SLAM errors")
    p.add_argument("--period", type=float, default=5.0, help="mission seconds between live searches")
    p.add_argument(
        "--no-depth",
        action="store_true",
        help="LiDAR only: the UAVs send no depth-camera points (default: both sensors, as the agent does)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _targets(args: argparse.Namespace) -> int:
    from coopsar.scenario import ScenarioError, load_scenario, shipped_scenario
    from gcs.search.evaluate import evaluate, format_table

    if args.period <= 0:
        print("coopsar eval targets: --period must be > 0", file=sys.stderr)
        return 2
    records = []
    for name in args.scenario or ["sapience"]:
        try:
            scenario = load_scenario(name if name.endswith(".json") else shipped_scenario(name))
        except ScenarioError as exc:
            print(exc, file=sys.stderr)
            return 2
        if not scenario.targets:
            print(f"coopsar eval targets: scenario {name!r} has no targets to score", file=sys.stderr)
            return 2
        records.append(evaluate(scenario, args.seed, args.period, depth=not args.no_depth))
    ok = all(r["pass"] for r in records)
    if args.json:
        print(json.dumps({"scenarios": records, "pass": ok}))
    else:
        print(format_table(records))
    return 0 if ok else 1
