"""``coopsar train allocation`` and ``coopsar bench allocation``.

Registration imports nothing heavy; the handlers import torch and the solvers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from coopsar.cli.main import CommandLine

METHODS = ("gat", "gat16", "greedy", "auction", "matching", "auto@0.05", "auto@1")
_MODEL_OPTIONS = (
    "features",
    "head_dim",
    "regret_weight",
    "ema_decay",
    "finetune",
    "si_samples",
    "freeze_bn",
    "first_extra",
    "min_tasks",
    "rollout_candidates",
    "rollout_first_share",
    "reinforce_share",
)
"""Training options that default to :class:`gcs.allocation.train.TrainConfig`'s values."""


def _train(args: argparse.Namespace) -> int:
    if args.scheme == "td3":
        from gcs.allocation.td3 import TD3Config, train_td3

        best = train_td3(TD3Config(run_dir=args.run_dir or "runs/allocation/td3", minutes=args.minutes, seed=args.seed))
    else:
        from gcs.allocation.train import TrainConfig, train

        cfg = TrainConfig(
            run_dir=args.run_dir or "runs/allocation/gat",
            minutes=args.minutes,
            imitation_minutes=min(args.imitation_minutes, args.minutes),
            seed=args.seed,
            **{k: v for k in _MODEL_OPTIONS if (v := getattr(args, k)) is not None},
        )
        best = train(cfg)
    if args.export:
        import torch

        from gcs.allocation.gat_allocator import GATAllocator
        from gcs.allocation.train import TrainConfig, choose_temperature, validation_cache_name, validation_set

        blob = torch.load(best, weights_only=False)
        temperature = 1.0
        if args.scheme != "td3" and args.temperatures:
            vcfg = TrainConfig()
            run_dir = Path(args.run_dir or "runs/allocation/gat")
            val = validation_set(run_dir.parent / validation_cache_name(vcfg.val_spec), vcfg.val_spec)
            temps = tuple(float(t) for t in args.temperatures.split(","))
            temperature, scores = choose_temperature(GATAllocator.load(best).net, val, temps)
            txt = ", ".join(f"T={t:g}: {v:.4f}" for t, v in scores.items())
            print(f"best-of-16 validation (ratio to auction): {txt}; sampling at T={temperature:g}")
        out = Path(args.export)
        out.parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "net": blob["net"],
                "arch": blob.get("arch", {}),
                "sample_temperature": temperature,
                "config": blob.get("config"),
                "val_ratio_to_auction": blob.get("val_ratio_to_auction"),
            },
            out,
        )
        print(f"exported {best} -> {out}")
    else:
        print(f"best weights: {best}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from gcs.allocation.bench import render, run
    from gcs.allocation.groups import GROUPS, fill_cache

    groups = tuple(g for g in GROUPS if not args.groups or g.label in args.groups.split(","))
    unknown = set(args.groups.split(",")) - {g.label for g in GROUPS} if args.groups else set()
    if unknown:
        print(f"unknown group(s) {', '.join(sorted(unknown))}; choose from {', '.join(g.label for g in GROUPS)}")
        return 2
    methods = tuple(args.methods.split(",")) if args.methods else METHODS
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
    from gcs.allocation.bench import render_side_by_side, side_by_side

    table = side_by_side(results)
    if args.json:
        print(json.dumps({"by_costs": results, "ratio_to_reference": table}, indent=1))
    else:
        print("\n\n".join(render(results[c]) for c in models) + "\n" + render_side_by_side(table, models))
    return 0


def register(cli: CommandLine) -> None:
    p = cli.subcommand("train", "allocation", "train the GAT task allocator", _train)
    p.add_argument(
        "--scheme",
        choices=("reinforce", "td3"),
        default="reinforce",
        help="DAgger warm start + REINFORCE with a shared baseline (default), or the paper's TD3",
    )
    p.add_argument("--minutes", type=float, default=55.0, help="wall-clock budget")
    p.add_argument("--imitation-minutes", type=float, default=30.0, help="DAgger phase length (reinforce scheme)")
    p.add_argument("--run-dir", default=None, help="checkpoints and logs (resumes when a checkpoint exists)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--features", type=int, default=None, help="feature set of the network (1, 2 or 3)")
    p.add_argument("--head-dim", type=int, default=None, help="width of each attention head")
    p.add_argument(
        "--regret-weight",
        type=float,
        default=None,
        help="weight of the exact-regret imitation term on small two-UAV states (0: one-hot labels only)",
    )
    p.add_argument(
        "--ema-decay", type=float, default=None, help="decay of the weight moving average scored beside the network"
    )
    p.add_argument(
        "--finetune",
        choices=("reinforce", "self_imitation", "rollout"),
        default=None,
        help="second phase: policy gradient, cross-entropy to the best of the policy's own sampled missions,"
        " or to the best greedily completed decision at one epoch (rollout improvement)",
    )
    p.add_argument(
        "--rollout-candidates", type=int, default=None, help="sampled decisions tried per instance (rollout mode)"
    )
    p.add_argument(
        "--rollout-first-share",
        type=float,
        default=None,
        help="probability that rollout mode improves the first epoch (else a later one)",
    )
    p.add_argument("--reinforce-share", type=float, default=None, help="share of REINFORCE iterations in rollout mode")
    p.add_argument("--si-samples", type=int, default=None, help="sampled missions per instance in self-imitation")
    p.add_argument(
        "--freeze-bn",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fly the second phase's missions with BatchNorm in eval mode (default: on)",
    )
    p.add_argument(
        "--first-extra", type=int, default=None, help="extra first decision epochs labelled per collection round"
    )
    p.add_argument("--min-tasks", type=int, default=None, help="smallest task count drawn for training (default 10)")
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
