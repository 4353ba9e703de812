"""``coopsar train allocation`` and ``coopsar bench allocation``.

Registration imports nothing heavy; the handlers import torch and the solvers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from coopsar.cli.main import CommandLine

METHODS = (
    "gat",
    "gat-ms",
    "gat-ms-aug",
    "gat-ms-replan",
    "gat16",
    "greedy",
    "auction",
    "matching",
    "auto@0.05",
    "auto@1",
)
DEFAULT_METHODS = tuple(m for m in METHODS if m != "gat-ms-replan")
"""``gat-ms-replan`` decodes hundreds of missions at every epoch: asked for by name only."""
_RECIPE_OPTIONS = (
    "minutes",
    "imitation_minutes",
    "seed",
    "first_extra",
    "min_tasks",
    "ray_workers",
    "ray_address",
    "rl_baseline",
)
"""Training options that default to :class:`gcs.allocation.training.train.TrainConfig`'s values."""


def _train(args: argparse.Namespace) -> int:
    from gcs.allocation.training.train import TrainConfig, export, train

    given = {k: v for k in _RECIPE_OPTIONS if (v := getattr(args, k)) is not None}
    if args.ray_workers is not None and args.ray_workers < 0:
        print(f"--ray-workers must be 0 (every core) or more, got {args.ray_workers}")
        return 2
    if args.rl_baseline not in (None, "starts", "samples"):
        print(f"--rl-baseline must be 'starts' or 'samples', got {args.rl_baseline!r}")
        return 2
    cfg = TrainConfig(run_dir=args.run_dir or TrainConfig.run_dir, **given)
    if args.bench_throughput:
        from gcs.allocation.training import throughput

        result = throughput.run(cfg, args.updates, cfg.ray_workers or 2)
        print(json.dumps(result, indent=1) if args.json else throughput.render(result))
        return 0
    cfg.imitation_minutes = min(cfg.imitation_minutes, cfg.minutes)
    best = train(cfg)
    if args.export:
        temps = tuple(float(t) for t in args.temperatures.split(",")) if args.temperatures else ()
        export(best, Path(args.export), Path(cfg.run_dir), temps)
        print(f"exported {best} -> {args.export}")
    else:
        print(f"best weights: {best}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from gcs.allocation.training.bench import render, run
    from gcs.allocation.training.groups import GROUPS, fill_cache

    groups = tuple(g for g in GROUPS if not args.groups or g.label in args.groups.split(","))
    unknown = set(args.groups.split(",")) - {g.label for g in GROUPS} if args.groups else set()
    if unknown:
        print(f"unknown group(s) {', '.join(sorted(unknown))}; choose from {', '.join(g.label for g in GROUPS)}")
        return 2
    methods = tuple(args.methods.split(",")) if args.methods else DEFAULT_METHODS
    bad = set(methods) - set(METHODS)
    if bad:
        print(f"unknown method(s) {', '.join(sorted(bad))}; choose from {', '.join(METHODS)}")
        return 2
    from coopsar.costs import KINDS

    models = tuple(args.costs.split(","))
    if set(models) - set(KINDS):
        print(f"unknown cost model(s) {', '.join(sorted(set(models) - set(KINDS)))}; choose from {', '.join(KINDS)}")
        return 2
    if args.refresh_reference:
        fill_cache(groups)
    results = {
        c: run(methods, groups, args.weights, args.limit, args.samples, scenarios=not args.no_scenarios, costs=c)
        for c in models
    }
    if len(models) == 1:
        result = results[models[0]]
        print(json.dumps(result, indent=1) if args.json else render(result))
        return 0
    from gcs.allocation.training.bench import render_side_by_side, side_by_side

    table = side_by_side(results)
    if args.json:
        print(json.dumps({"by_costs": results, "ratio_to_reference": table}, indent=1))
    else:
        print("\n\n".join(render(results[c]) for c in models) + "\n" + render_side_by_side(table, models))
    return 0


def register(cli: CommandLine) -> None:
    p = cli.subcommand("train", "allocation", "train the GAT task allocator (the shipped recipe)", _train)
    p.add_argument("--minutes", type=float, default=None, help="wall-clock budget (default 58)")
    p.add_argument("--imitation-minutes", type=float, default=None, help="imitation (DAgger) phase length (default 38)")
    p.add_argument("--run-dir", default=None, help="checkpoints and logs (resumes when a checkpoint exists)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument(
        "--first-extra", type=int, default=None, help="extra first decision epochs labelled per round (default 5)"
    )
    p.add_argument("--min-tasks", type=int, default=None, help="smallest task count drawn for training (default 6)")
    p.add_argument(
        "--ray-workers", type=int, default=None, help="REINFORCE rollout workers (default 0: every core; 1: no Ray)"
    )
    p.add_argument(
        "--ray-address", default=None, help="join this Ray cluster (e.g. 10.0.0.5:6379) instead of a local one"
    )
    p.add_argument("--rl-baseline", default=None, help="starts (POMO multi-start, default) or samples")
    p.add_argument(
        "--bench-throughput",
        action="store_true",
        help="measure REINFORCE env steps/s, one process vs Ray workers (2 unless --ray-workers), and exit",
    )
    p.add_argument("--updates", type=int, default=6, help="updates per side of --bench-throughput")
    p.add_argument("--json", action="store_true", help="--bench-throughput: one JSON object instead of a table")
    p.add_argument("--export", default=None, help="copy the best weights here (e.g. gcs/allocation/weights/gat.pt)")
    p.add_argument(
        "--temperatures",
        default="1,0.7,0.5,0.35",
        help="sampling temperatures tried on the validation set at export (best-of-16); empty for 1",
    )
    b = cli.subcommand("bench", "allocation", "compare the GAT allocator with the baselines and the reference", _bench)
    b.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    b.add_argument("--groups", default=None, help="comma-separated subset of 2x10,3x20,5x50")
    b.add_argument("--methods", default=None, help=f"comma-separated subset of {','.join(METHODS)}")
    b.add_argument("--limit", type=int, default=None, help="instances per group (default: all)")
    b.add_argument("--samples", type=int, default=16, help="sampled rollouts of gat16")
    b.add_argument("--weights", default=None, help="GAT weights (default: the shipped file)")
    b.add_argument("--no-scenarios", action="store_true", help="skip the sapience and demo tables")
    b.add_argument(
        "--costs",
        default="distance",
        help="comma-separated cost models to run under: distance (metres, cached reference), time (seconds)",
    )
    b.add_argument("--refresh-reference", action="store_true", help="solve missing or stale reference entries first")
