"""``coopsar train guidance``, ``coopsar eval guidance``, ``coopsar bench policy``.

Registration imports nothing heavy; each handler imports torch and the simulator itself.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from coopsar.cli.main import CommandLine
from coopsar.threads import use_threads


def _yes_no(text: str) -> bool:
    """``yes``/``no`` (or ``true``/``false``, ``1``/``0``) for a boolean training option."""
    t = text.strip().lower()
    if t in ("yes", "true", "1"):
        return True
    if t in ("no", "false", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected yes or no, got {text!r}")


_TRAIN_OPTIONS: tuple[tuple[str, str, type, str], ...] = (
    ("--steps", "steps", int, "TD3 env steps after the warm start"),
    ("--seed", "seed", int, "seed of torch, numpy and the envs"),
    ("--bc-weight", "bc_weight", float, "TD3+BC pull towards the teacher during TD3 (0 = plain TD3)"),
    ("--envs-per-group", "envs_per_group", int, "copies per course env group (5 groups; family buildings 1 each)"),
    ("--eval-every", "eval_every", int, "TD3 env steps between snapshot evaluations"),
    ("--threads", "threads", int, "torch threads"),
    ("--dagger-rounds", "dagger_rounds", int, "behaviour-cloning DAgger rounds"),
    ("--bc-round-steps", "bc_round_steps", int, "env steps collected per DAgger round"),
    ("--bc-updates", "bc_updates", int, "BC minibatch updates per DAgger round"),
    ("--bc-batch", "bc_batch", int, "BC minibatch size"),
    ("--critic-updates", "critic_updates", int, "critic pre-training updates after BC"),
    ("--eval-runs", "eval_runs_val", int, "validation runs per snapshot evaluation"),
    ("--family-buildings", "family_buildings", int, "train-split buildings per generator family in the env mix"),
    ("--teacher-half-width", "teacher_half_width", float, "blend teacher's swept-path half width, m (0: half-plane)"),
    ("--teacher-depth-band", "teacher_depth_band", float, "blend teacher's depth band, m (0: the planar scan only)"),
    ("--teacher-gap-lookahead", "teacher_gap_lookahead", float, "blend teacher's clear-heading lookahead, m (0: off)"),
    (
        "--teacher-turn-first",
        "teacher_turn_first",
        _yes_no,
        "blend teacher turns first, keeps floor and overhang clearance, slows in narrow passages (yes|no)",
    ),
)
"""``coopsar train guidance`` options: flag, :class:`TrainConfig` field, type, help. Defaults are the dataclass's."""


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "train",
        "guidance",
        "train the guidance policy (DAgger BC of the blend teacher, critic pre-training, TD3); resumable. "
        "Every option left out takes the shipped recipe's value (agents.guidance.training.train.TrainConfig)",
        _train,
    )
    for flag, field, kind, what in _TRAIN_OPTIONS:
        metavar = flag[2:].upper().replace("-", "_")
        p.add_argument(flag, dest=field, type=kind, default=None, metavar=metavar, help=f"{what} (TrainConfig.{field})")
    p.add_argument("--out", help="run directory (default: runs/guidance/apf-blend-s<seed>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    p.add_argument("--no-select", action="store_true", help="skip model selection at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = cli.subcommand(
        "eval", "guidance", "fly the guidance policy, bare or in the deployed stack, over a course or scenario", _eval
    )
    p.add_argument("--weights", help="actor .pt or checkpoint (default: the shipped weights)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--course", help="validation (default), training, generated:SEED or a course JSON")
    where.add_argument(
        "--scenario",
        help="any scenario, flown as a walk over its graph: a scenario JSON, a shipped name (sapience, demo) "
        "or FAMILY:SEED for a generated building",
    )
    p.add_argument(
        "--stack",
        choices=("bare", "deployed"),
        default="bare",
        help="bare: the policy alone in the batched env (with the APF references); deployed: policy + safety "
        "layer + path follower through the agent's own loop, in lock step with the SITL sensors (default: bare)",
    )
    p.add_argument(
        "--late-ticks",
        default=None,
        metavar="P:MAX_S",
        help="deployed stack: also fly it with late control ticks (CPU starvation): before a tick, with "
        "probability P the loop misses up to MAX_S seconds while the vehicle flies on (e.g. 0.3:1.3); "
        "printed beside the on-time row",
    )
    p.add_argument("--goals", type=int, default=12, help="goals of the walk over a --scenario graph (default 12)")
    p.add_argument("--walk-seed", type=int, default=0, help="seed of the walk over a --scenario graph (default 0)")
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument(
        "--no-reference", action="store_true", help="skip the APF controllers (bare stack; deployed flies none)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")

    p = cli.subcommand("bench", "policy", "guidance actor forward-pass latency and CPU-technique costs", _bench_policy)
    p.add_argument("--weights", help="actor .pt (default: the shipped weights)")
    p.add_argument("--repeats", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", action="store_true")


def _train(args: argparse.Namespace) -> int:
    use_threads(1)
    from agents.guidance.training.train import TrainConfig, Trainer

    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "checkpoint.pt").is_file():
            print(f"error: no checkpoint.pt in {run_dir}", file=sys.stderr)
            return 2
        try:
            trainer = Trainer.resume(run_dir, progress=not args.quiet, steps=args.steps)
        except ValueError as e:
            print(f"error: {run_dir}: {e}", file=sys.stderr)
            return 2
    else:
        given = {field: getattr(args, field) for _, field, _, _ in _TRAIN_OPTIONS if getattr(args, field) is not None}
        if given.get("steps", 0) < 0:
            print("error: --steps must be >= 0", file=sys.stderr)
            return 2
        cfg = TrainConfig(**given)
        run_dir = Path(args.out or f"runs/guidance/apf-blend-s{cfg.seed}")
        if (run_dir / "checkpoint.pt").exists():
            print(f"error: {run_dir} already holds a run; use --resume {run_dir} or another --out", file=sys.stderr)
            return 2
        trainer = Trainer(cfg, run_dir, progress=not args.quiet)
    out = trainer.run()
    print(f"run directory: {out} (log.csv, learning_curve.png, snapshots/)")
    if not args.no_select:
        from agents.guidance.training.select import format_selection, select_model

        sel = select_model(out, train_runs=3, top_k=2)
        print(format_selection(sel))
    return 0


def _eval(args: argparse.Namespace) -> int:
    use_threads(1)
    from agents.guidance.policy import GuidancePolicy
    from agents.guidance.training.courses import load_course, scenario_course
    from agents.guidance.training.evaluate import apf_act, evaluate_course, format_results, policy_act
    from agents.guidance.training.train import TrainConfig

    if args.runs < 1 or args.goals < 1:
        print("error: --runs and --goals must be >= 1", file=sys.stderr)
        return 2
    try:
        late = _late_ticks(args.late_ticks)
    except ValueError as e:
        print(f"error: --late-ticks: {e}", file=sys.stderr)
        return 2
    if late is not None and args.stack != "deployed":
        print("error: --late-ticks needs --stack deployed (the bare policy has no control loop)", file=sys.stderr)
        return 2
    name = args.scenario or args.course or "validation"
    try:
        course = scenario_course(args.scenario, args.walk_seed, args.goals) if args.scenario else load_course(name)
        policy = GuidancePolicy.load(args.weights)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.stack == "deployed":
        from agents.guidance.training.deployed import evaluate_deployed
        from agents.lockstep import FlightConfig

        rows = {"deployed stack (learned)": evaluate_deployed(course, policy, policy.depth_shape, args.runs, args.seed)}
        if late is not None:
            cfg = FlightConfig(late_tick_p=late[0], late_tick_max_s=late[1])
            rows[f"late ticks {late[0]:g}:{late[1]:g} s"] = evaluate_deployed(
                course, policy, policy.depth_shape, args.runs, args.seed, cfg
            )
    else:
        act = policy_act(policy)
        rows = {"learned policy": evaluate_course(act, course, args.runs, args.seed, policy.depth_shape)}
        if not args.no_reference:
            rows["APF (paper a*)"] = evaluate_course(apf_act, course, args.runs, args.seed, policy.depth_shape)
            rows["APF blend (teacher)"] = evaluate_course(
                TrainConfig().teacher, course, args.runs, args.seed, policy.depth_shape
            )
    if args.json:
        print(
            json.dumps(
                {
                    "course" if not args.scenario else "scenario": name,
                    "stack": args.stack,
                    "goals_per_run": course.n_goals,
                    "runs": args.runs,
                    "weights": args.weights or "shipped",
                    "results": {k: v.to_dict() for k, v in rows.items()},
                }
            )
        )
    else:
        print(format_results(rows, f"{name} ({args.stack} stack, {course.n_goals} goals)", args.runs))
    return 0


def _late_ticks(text: str | None) -> tuple[float, float] | None:
    """``P:MAX_S`` -> ``(P, MAX_S)``, checked as :class:`agents.lockstep.FlightConfig` checks it."""
    from agents.lockstep import FlightConfig

    if text is None:
        return None
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"expected P:MAX_S (e.g. 0.3:1.3), got {text!r}")
    try:
        p, most = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"P and MAX_S must be numbers, got {text!r}") from None
    FlightConfig(late_tick_p=p, late_tick_max_s=most)  # raises with the reason
    return p, most


def _bench_policy(args: argparse.Namespace) -> int:
    use_threads(args.threads)
    from agents.guidance.training.bench_policy import format_table, run_bench

    res = run_bench(args.weights, repeats=args.repeats)
    print(json.dumps(res) if args.json else format_table(res))
    return 0
