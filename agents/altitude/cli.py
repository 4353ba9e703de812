"""``coopsar eval altitude``: score the altitude filter on seeded simulated flights."""

from __future__ import annotations

import argparse
import json
import math
import sys

from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "eval",
        "altitude",
        "fly seeded multi-level flights; RMS/max z error of raw SLAM, depth only and the filter; level changes",
        _eval,
    )
    p.add_argument("--scenario", default="sapience", help="shipped scenario name or a JSON file (default: sapience)")
    p.add_argument("--flights", type=int, default=20, help="number of seeded flights (default: 20)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default: 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--png", metavar="PATH", help="write the x/y/z-against-time figure of flight 0 here")
    p.add_argument(
        "--resolution",
        metavar="WxH",
        default="212x120",
        help="downward depth resolution (default 212x120: D455 848x480 decimated by 4)",
    )


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution must look like 106x60, got {text!r}") from None
    return w, h


def _eval(args: argparse.Namespace) -> int:
    from coopsar.scenario import ScenarioError, load_scenario, shipped_scenario

    if args.flights < 1:
        print(f"--flights must be >= 1, got {args.flights}", file=sys.stderr)
        return 2
    try:
        w, h = _resolution(args.resolution)
        from sim.sensors.downward import DownwardCameraParams

        camera = DownwardCameraParams(width=w, height=h)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        path = args.scenario if args.scenario.endswith(".json") else shipped_scenario(args.scenario)
        scenario = load_scenario(path)
    except (ScenarioError, FileNotFoundError, OSError) as exc:
        print(f"cannot load scenario {args.scenario!r}: {exc}", file=sys.stderr)
        return 2
    from agents.altitude.eval import EvalConfig, format_table, run_eval, write_figure

    if not args.json:
        print(f"flying {args.flights} flights on {args.scenario} (seed {args.seed})...", file=sys.stderr)
    cfg = EvalConfig(flights=args.flights, seed=args.seed, camera=camera)
    result = run_eval(scenario, cfg, args.scenario, progress=not args.json)
    if args.png:
        out = write_figure(result, args.png)
        if not args.json:
            print(f"wrote {out}", file=sys.stderr)
    if args.json:
        print(json.dumps(_finite(result.to_json()), indent=2))
    else:
        print(format_table(result))
    return 0


def _finite(obj: object) -> object:
    """JSON has no NaN: replace non-finite floats with None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj
