"""``coopsar scenario validate|show|schema|generate``."""

from __future__ import annotations

import argparse
import json
import sys

from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "scenario",
        "validate",
        "validate a scenario file; exit 1 with the JSON path of each problem (warnings are printed, exit 0)",
        _validate,
    )
    p.add_argument("file")
    p = cli.subcommand("scenario", "show", "print a human summary of a scenario", _show)
    p.add_argument("file")
    cli.subcommand("scenario", "schema", "print the scenario JSON Schema", _schema)
    p = cli.subcommand("scenario", "generate", "write a seeded procedural scenario as JSON", _generate)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--uavs", type=int, default=2)
    p.add_argument("--tasks", type=int, default=10)
    p.add_argument("--walls", type=int, default=2)
    p.add_argument("--obstacles", type=int, default=3)
    p.add_argument("--platform", action="store_true")
    p.add_argument(
        "--family",
        help="a building family instead of the open hall: rooms, aisles, pillars, clutter, mezzanine, deadends "
        "(--uavs applies; the layout, tasks and split follow from the family and seed)",
    )
    p.add_argument("--targets", type=int, default=0, help="random targets (mannequins, boxes) to add")
    p.add_argument("--clutter", type=int, default=0, help="random clutter objects (debris, furniture) to add")
    p.add_argument("-o", "--output", help="file to write (default: stdout)")


def _load(path: str):
    from coopsar.scenario import ScenarioError, load_scenario, shipped_scenario

    try:
        return load_scenario(path if path.endswith(".json") else shipped_scenario(path))
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return None


def _validate(args: argparse.Namespace) -> int:
    s = _load(args.file)
    if s is None:
        return 1
    from coopsar.validation import semantic_warnings

    warnings = semantic_warnings(s)
    note = f", {len(warnings)} warning(s)" if warnings else ""
    print(f"{args.file}: valid ({len(s.graph.nodes)} nodes, {len(s.uavs)} UAVs, {len(s.missions)} missions{note})")
    for path, msg in warnings:
        print(f"  warning: {path}: {msg}")
    return 0


def _show(args: argparse.Namespace) -> int:
    s = _load(args.file)
    if s is None:
        return 1
    from coopsar.summary import summarise

    print(summarise(s))
    return 0


def _schema(_args: argparse.Namespace) -> int:
    from coopsar.scenario import Scenario

    print(json.dumps(Scenario.model_json_schema(), indent=2))
    return 0


def _generate(args: argparse.Namespace) -> int:
    from coopsar.generate import GeneratorConfig, generate_scenario

    if args.family:
        from coopsar.families import generate_building

        try:
            s = generate_building(args.family, args.seed, n_uavs=args.uavs).scenario
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    else:
        cfg = GeneratorConfig(
            n_uavs=args.uavs, n_tasks=args.tasks, n_walls=args.walls, n_obstacles=args.obstacles, platform=args.platform
        )
        s = generate_scenario(args.seed, cfg)
    if args.targets or args.clutter:
        from coopsar.placement import place_objects
        from coopsar.scenario import ScenarioError

        try:
            s = place_objects(s, args.seed, args.targets, args.clutter)
        except (ScenarioError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    text = json.dumps(s.model_dump(mode="json", exclude_none=True), indent=2)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0
