"""``coopsar bench all`` (the benchmark record) and ``coopsar bench compare A B``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "bench", "all", "run the short benchmarks and print one JSON summary with the machine's load", _all
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON (the default output is a table)")
    p.add_argument("--quick", action="store_true", help="smaller settings (at most ~10 minutes on a 2-core box)")
    p.add_argument("--only", default=None, help="comma-separated subset (sim,policy,map,server,...)")
    p.add_argument("-o", "--output", type=Path, default=None, help="also write the JSON summary to this file")
    p = cli.subcommand(
        "bench", "compare", "compare two `bench all --json` summaries; flags figures >25%% worse (exit 1)", _compare
    )
    p.add_argument("a", type=Path, help="the baseline summary")
    p.add_argument("b", type=Path, help="the summary to check")
    p.add_argument("--ratio", type=float, default=None, help="flag figures worse than this ratio (default 1.25)")


def _all(args: argparse.Namespace) -> int:
    from coopsar import benchrecord

    only = [s.strip() for s in args.only.split(",") if s.strip()] if args.only else None
    try:
        summary = benchrecord.run_all(args.quick, only, log=lambda s: print(s, file=sys.stderr, flush=True))
    except ValueError as exc:
        print(f"bench all: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(summary, indent=1)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text + "\n")
    if args.json:
        print(text)
    else:
        for name, e in summary["benches"].items():
            print(f"{name}: {'ok' if e['ok'] else 'FAILED: ' + str(e['error'])} ({e['wall_s']} s)")
            for fig, v in e["figures"].items():
                print(f"  {fig} = {v['value']:.4g} ({v['better']} is better)")
        m = summary["machine"]
        print(f"cpus {m['cpu_count']}, load {m['load_start']} -> {m['load_end']}, {summary['wall_s']} s")
    return 0 if all(e["ok"] for e in summary["benches"].values()) else 1


def _compare(args: argparse.Namespace) -> int:
    from coopsar import benchrecord

    ratio = benchrecord.WORSE_RATIO if args.ratio is None else args.ratio
    if not ratio >= 1.0:
        print(f"bench compare: --ratio must be at least 1, got {ratio}", file=sys.stderr)
        return 2
    try:
        a, b = benchrecord.load_summary(args.a), benchrecord.load_summary(args.b)
    except ValueError as exc:
        print(f"bench compare: {exc}", file=sys.stderr)
        return 2
    text, flagged = benchrecord.format_compare(a, b, ratio)
    print(text)
    return 1 if flagged else 0
