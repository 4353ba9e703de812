"""``coopsar bench allocation``: every method side by side on the shipped scenarios and the
seeded random groups, with the paper's columns and the makespan gap to the reference.

Columns per method: total distance, makespan (largest distance flown by one UAV, open
paths), steps (moves of the busiest UAV) and decision latency (wall time of one
``allocate`` call). On the random groups: mean, median and p95 of the makespan gap to the
cached reference (:mod:`gcs.allocation.training.groups`) and the share of instances where the GAT
beats each baseline. ``gat`` is one greedy rollout (the paper's decoding); ``gat-ms``
multi-start greedy decoding (one rollout per first task, batched, the best kept,
:func:`gcs.allocation.decoding.multi_start`); ``gat-ms-aug`` the same over 8 UAV orders
(every order of 2 or 3 UAVs); ``gat-ms-replan`` multi-start anew at every decision
epoch from every (asker, task) start and 8 UAV orders, keeping the current plan unless the
new one is cheaper (by name only: hundreds of missions per epoch); ``gat16`` the best of
16 sampled rollouts, sampled at the softmax temperature stored with the weights (``sample_temperature``, chosen on the
training validation set; 1 when absent). The latency of these batched rows is per
decision step, i.e. one forward pass over all their rollouts and its decoding (for
``gat16`` before: one sampled mission); ``mission_p50_ms`` / ``mission_p95_ms`` is the
wall time of the whole batched decoding of a mission.

``auto@0.05`` and ``auto@1`` are the anytime planner (:mod:`gcs.allocation.auto`) at 50 ms
and 1 s deadlines, served by one planner worker process; their latency is the caller's wait
(about the deadline at each planning epoch, near zero while it follows its plan), their
``first_plan`` the worker's time to its first complete plan, and ``plan_methods`` counts
which stage produced each adopted plan. ``costs`` picks the cost model
(:mod:`coopsar.costs`): ``distance`` (metres; the cached reference) or ``time`` (seconds
with dwell; the reference is solved live).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from coopsar.threads import use_threads
from gcs.allocation.instance import AllocationInstance, from_scenario
from gcs.allocation.training.groups import GROUPS, Group, fingerprint, load_cache, solve_reference
from gcs.allocation.training.rollout import rollout

BASELINES = ("greedy", "auction", "matching")
AUTO_TARGETS = {"2x10": 1.0, "3x20": 1.0, "5x50": 1.0}
"""Mean makespan gap to the reference (percent) the anytime planner at 1 s should stay within."""
AUTO = "auto@1"
FIRST_PLAN_TARGET_MS = 50.0
TARGETS = {"2x10": 5.0, "3x20": 8.0, "5x50": 10.0}
"""Greedy-decoding mean gap targets (percent) per group."""
MULTI_START_TARGETS = {"2x10": 3.0, "3x20": 5.0, "5x50": 6.0}
"""Multi-start (deterministic) mean gap targets (percent) per group, issue 24."""
MULTI_START_LATENCY_MS = 50.0
"""Multi-start at 5x50: p95 per decision step."""
SAMPLED_TARGET = 5.0


@dataclass
class MethodRuns:
    """Per-instance results of one method on one set of instances."""

    makespan: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    latencies_s: list[float] = field(default_factory=list)
    first_plan_s: list[float] = field(default_factory=list)
    mission_s: list[float] = field(default_factory=list)
    plan_methods: dict[str, int] = field(default_factory=dict)

    def add_auto(self, allocator) -> None:
        """Record an ``auto`` mission's plans: time to the first complete plan, producing stage."""
        for method, _status in allocator.plans:
            self.plan_methods[method] = self.plan_methods.get(method, 0) + 1
        for entry in allocator.first_plans_s:
            self.first_plan_s.append(entry)

    def add(self, makespan: float, total: float, steps: int, latencies: list[float]) -> None:
        self.makespan.append(makespan)
        self.total.append(total)
        self.steps.append(steps)
        self.latencies_s.extend(latencies)

    def summary(self) -> dict[str, float]:
        lat = np.array(self.latencies_s) * 1000 if self.latencies_s else np.array([np.nan])
        return (
            {
                "total_distance": float(np.mean(self.total)),
                "makespan": float(np.mean(self.makespan)),
                "steps": float(np.mean(self.steps)),
                "latency_p50_ms": float(np.percentile(lat, 50)),
                "latency_p95_ms": float(np.percentile(lat, 95)),
            }
            | self._auto_summary()
            | self._mission_summary()
        )

    def _mission_summary(self) -> dict[str, float]:
        if not self.mission_s:
            return {}
        ms = np.array(self.mission_s) * 1000
        return {"mission_p50_ms": float(np.percentile(ms, 50)), "mission_p95_ms": float(np.percentile(ms, 95))}

    def _auto_summary(self) -> dict[str, object]:
        if not self.plan_methods:
            return {}
        first = np.array(self.first_plan_s) * 1000 if self.first_plan_s else np.array([np.nan])
        return {
            "first_plan_p50_ms": float(np.percentile(first, 50)),
            "first_plan_p95_ms": float(np.percentile(first, 95)),
            "plan_methods": dict(sorted(self.plan_methods.items(), key=lambda kv: -kv[1])),
        }


def best_of_samples(weights: str | None, instance: AllocationInstance, samples: int, seed: int):
    """Best (by makespan, then total) of ``samples`` sampled GAT missions, run as one batch.

    Returns ``(makespan, total, steps, seconds, step seconds)`` in metres.
    """
    import torch

    from gcs.allocation.decoding import run_batch
    from gcs.allocation.features import instance_scale

    gat = _gat(weights)
    net = gat.net
    s = instance_scale(instance.dist, instance.n_uavs)
    d = torch.as_tensor(instance.dist / s, dtype=torch.float32)[None].repeat(samples, 1, 1)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    with torch.no_grad():
        res = run_batch(net, d, instance.n_uavs, sample=True, generator=gen, temperature=gat.temperature)
    dt = time.perf_counter() - t0
    mk = res.makespan.numpy() * s
    tot = res.total.numpy() * s
    i = int(np.lexsort((tot, np.round(mk, 9)))[0])
    return float(mk[i]), float(tot[i]), int(res.steps[i]), dt, res.step_s


@functools.lru_cache(maxsize=4)
def _gat(weights: str | None):
    from gcs.allocation.gat_allocator import GATAllocator

    return GATAllocator.load(weights)


@functools.lru_cache(maxsize=2)
def _planner(weights: str | None):
    """One started planner worker for all ``auto`` runs (its start-up is not measured)."""
    from gcs.allocation.planner import Planner

    p = Planner(weights)
    if not p.start(wait_s=600.0):
        raise RuntimeError("planner worker did not start within 600 s")
    return p


def _make(name: str, weights: str | None):
    from gcs.allocation.registry import make_allocator

    if name.startswith("auto"):
        return make_allocator(name, planner=_planner(weights))
    if name.startswith("gat-ms"):
        return make_allocator(name, weights=weights)
    return _gat(weights) if name == "gat" else make_allocator(name)


def _fly(runs: MethodRuns, method: str, weights: str | None, inst: AllocationInstance) -> None:
    alloc = _make(method, weights)
    r = rollout(alloc, inst)
    if method.startswith("gat-ms"):
        # its batched decision steps are the decisions (one plan per mission, or one per
        # epoch with gat-ms-replan); the mission's decoding time is all its plans'
        runs.add(r.makespan, r.total_distance, r.steps, alloc.plan_steps_s)
        runs.mission_s.append(sum(alloc.plans_s))
    else:
        runs.add(r.makespan, r.total_distance, r.steps, r.latencies_s)
    if method.startswith("auto"):
        runs.add_auto(alloc)


def _sampled(runs: MethodRuns, weights: str | None, inst: AllocationInstance, samples: int, seed: int) -> None:
    mk, tot, st, dt, step_s = best_of_samples(weights, inst, samples, seed)
    runs.add(mk, tot, st, step_s)
    runs.mission_s.append(dt)


def run_scenarios(
    methods: tuple[str, ...], weights: str | None, costs: str = "distance"
) -> dict[str, dict[str, dict[str, float]]]:
    """Paper's table for the shipped scenarios (reference solved live, exactly)."""
    from coopsar.scenario import load_scenario, shipped_scenario

    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in ("sapience", "demo"):
        inst = from_scenario(load_scenario(shipped_scenario(name)), costs=costs)
        rows: dict[str, dict[str, float]] = {}
        for method in methods:
            runs = MethodRuns()
            if method == "gat16":
                _sampled(runs, weights, inst, 16, 0)
            elif method == "reference":
                entry, dt = solve_reference(inst, 10.0)
                runs.add(entry.makespan, entry.total_distance, max(len(r) for r in entry.routes), [dt])
            else:
                _fly(runs, method, weights, inst)
            rows[method] = runs.summary()
        out[name] = rows
    return out


def run_group(
    group: Group,
    methods: tuple[str, ...],
    weights: str | None,
    limit: int | None,
    samples: int,
    costs: str = "distance",
) -> dict[str, object]:
    """All methods on one random group, with gaps to the cached reference (live for ``time``)."""
    from gcs.allocation.instance import generated

    cache = load_cache() if costs == "distance" else {}
    runs = {m: MethodRuns() for m in methods}
    refs: list[float] = []
    ref_runs = MethodRuns()
    stale = 0
    for seed in group.seeds(limit):
        inst = generated(seed, group.n_uavs, group.n_tasks, costs)
        key = f"{group.label}#{inst.seed}"
        entry = cache.get(key)
        if entry is None or entry.fingerprint != fingerprint(inst):
            entry, _ = solve_reference(inst, group.time_limit_s)
            stale += 1
        refs.append(entry.makespan)
        ref_runs.add(entry.makespan, entry.total_distance, max(len(r) for r in entry.routes), [entry.solve_s])
        for method in methods:
            if method == "gat16":
                _sampled(runs[method], weights, inst, samples, int(inst.seed or 0))
            else:
                _fly(runs[method], method, weights, inst)
    ref = np.array(refs)
    table: dict[str, dict[str, float]] = {}
    for method, mr in runs.items():
        gap = (np.array(mr.makespan) / ref - 1.0) * 100.0
        row = mr.summary()
        row.update(
            gap_mean_pct=float(gap.mean()),
            gap_median_pct=float(np.median(gap)),
            gap_p95_pct=float(np.percentile(gap, 95)),
        )
        table[method] = row
    table["reference"] = ref_runs.summary() | {"gap_mean_pct": 0.0, "gap_median_pct": 0.0, "gap_p95_pct": 0.0}
    beats: dict[str, dict[str, float]] = {}
    for gat in ("gat", "gat-ms", "gat-ms-aug", "gat-ms-replan", "gat16"):
        if gat not in runs:
            continue
        g = np.array(runs[gat].makespan)
        beats[gat] = {b: float(np.mean(g < np.array(runs[b].makespan) - 1e-6)) for b in BASELINES if b in runs}
    return {"instances": len(refs), "reference_recomputed": stale, "methods": table, "gat_beats_share": beats}


def check_targets(groups: dict[str, dict]) -> list[dict[str, object]]:
    """The issue's targets, each with the figure reached and whether it is met."""
    out = []
    for label, res in groups.items():
        t = res["methods"]
        if "gat" in t and label in TARGETS:
            out.append(
                {
                    "target": f"{label}: gat greedy mean gap <= {TARGETS[label]}%",
                    "value": t["gat"]["gap_mean_pct"],
                    "met": t["gat"]["gap_mean_pct"] <= TARGETS[label],
                }
            )
        for ms in ("gat-ms", "gat-ms-aug", "gat-ms-replan"):
            if ms in t and label in MULTI_START_TARGETS:
                gap = t[ms]["gap_mean_pct"]
                limit = MULTI_START_TARGETS[label]
                out.append({"target": f"{label}: {ms} mean gap <= {limit}%", "value": gap, "met": gap <= limit})
            if ms in t and label == "5x50":
                v = t[ms]["latency_p95_ms"]
                lim = MULTI_START_LATENCY_MS
                out.append({"target": f"5x50: {ms} p95 per decision step <= {lim:g} ms", "value": v, "met": v <= lim})
        if "gat16" in t:
            out.append(
                {
                    "target": f"{label}: gat best-of-16 mean gap <= {SAMPLED_TARGET}%",
                    "value": t["gat16"]["gap_mean_pct"],
                    "met": t["gat16"]["gap_mean_pct"] <= SAMPLED_TARGET,
                }
            )
        if "gat" in t:
            for b in BASELINES:
                if b in t:
                    out.append(
                        {
                            "target": f"{label}: gat mean makespan < {b}",
                            "value": t["gat"]["makespan"] - t[b]["makespan"],
                            "met": t["gat"]["makespan"] < t[b]["makespan"],
                        }
                    )
            share = res["gat_beats_share"].get("gat", {}).get("greedy")
            if share is not None:
                out.append(
                    {"target": f"{label}: gat beats greedy on >= 90%", "value": share * 100, "met": share >= 0.9}
                )
        if AUTO in t and label in AUTO_TARGETS:
            gap = t[AUTO]["gap_mean_pct"]
            out.append(
                {
                    "target": f"{label}: {AUTO} mean gap to the reference <= {AUTO_TARGETS[label]}%",
                    "value": gap,
                    "met": gap <= AUTO_TARGETS[label],
                }
            )
        if label == "5x50" and AUTO in t and "first_plan_p95_ms" in t[AUTO]:
            v = t[AUTO]["first_plan_p95_ms"]
            out.append({"target": "5x50: auto first plan p95 <= 50 ms", "value": v, "met": v <= FIRST_PLAN_TARGET_MS})
        if label == "5x50" and "gat" in t:
            p50, p95 = t["gat"]["latency_p50_ms"], t["gat"]["latency_p95_ms"]
            out.append({"target": "5x50: gat decision p50 <= 10 ms", "value": p50, "met": p50 <= 10})
            out.append({"target": "5x50: gat decision p95 <= 25 ms", "value": p95, "met": p95 <= 25})
    return out


def check_scenarios(scenarios: dict[str, dict[str, dict[str, float]]]) -> list[dict[str, object]]:
    """``auto`` and the GAT's deterministic decodings (the paper's claim on its demo layout)
    no worse than every classical baseline on each shipped layout."""
    out = []
    checked = ("gat", "gat-ms", "gat-ms-aug", "gat-ms-replan")
    for name, rows in scenarios.items():
        for auto in (m for m in rows if m.startswith("auto") or m in checked):
            best = min(rows[b]["makespan"] for b in BASELINES if b in rows)
            v = rows[auto]["makespan"] - best
            out.append({"target": f"{name}: {auto} <= best of {', '.join(BASELINES)}", "value": v, "met": v <= 1e-9})
    return out


def run(
    methods: tuple[str, ...],
    groups: tuple[Group, ...] = GROUPS,
    weights: str | None = None,
    limit: int | None = None,
    samples: int = 16,
    scenarios: bool = True,
    costs: str = "distance",
) -> dict[str, object]:
    """The whole benchmark as one JSON-able object, under one cost model."""

    use_threads(1, numba=False)
    t0 = time.time()
    unit = "m" if costs == "distance" else "s"
    out: dict[str, object] = {
        "costs": costs,
        "makespan_model": f"open paths (no return home); makespan = largest cost of one UAV ({unit})",
        "reference": {
            g.label: ("exact DP" if g.time_limit_s == 0 else f"OR-Tools, {g.time_limit_s:g} s per setting")
            for g in groups
        },
    }
    if scenarios:
        out["scenarios"] = run_scenarios((*methods, "reference"), weights, costs)
    res = {g.label: run_group(g, methods, weights, limit, samples, costs) for g in groups}
    out["groups"] = res
    out["targets"] = check_targets(res) + (check_scenarios(out["scenarios"]) if scenarios else [])
    out["wall_s"] = round(time.time() - t0, 1)
    return out


def _fmt(v: float, nd: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.{nd}f}"


def render(result: dict[str, object]) -> str:
    """Plain-text tables of :func:`run`'s result."""
    lines = [f"cost model: {result.get('costs', 'distance')}; makespan model: {result['makespan_model']}"]
    for name, rows in result.get("scenarios", {}).items():
        lines.append(f"\n{name}: total distance (m) | makespan (m) | steps | latency p50 (ms)")
        for m, r in rows.items():
            lines.append(
                f"  {m:<10} {_fmt(r['total_distance']):>8} {_fmt(r['makespan']):>8} {_fmt(r['steps'], 0):>5}"
                f" {_fmt(r['latency_p50_ms'], 3):>9}"
            )
    for label, g in result["groups"].items():
        lines.append(
            f"\n{label} ({g['instances']} instances, reference: {result['reference'][label]}):"
            "\n  method       total   makespan  steps  gap mean  median    p95   lat p50   lat p95 (ms)"
        )
        for m, r in g["methods"].items():
            lines.append(
                f"  {m:<10} {_fmt(r['total_distance']):>8} {_fmt(r['makespan']):>9} {_fmt(r['steps'], 1):>6}"
                f" {_fmt(r['gap_mean_pct']):>8}% {_fmt(r['gap_median_pct']):>6}% {_fmt(r['gap_p95_pct']):>6}%"
                f" {_fmt(r['latency_p50_ms'], 3):>9} {_fmt(r['latency_p95_ms'], 3):>9}"
            )
        for m, r in g["methods"].items():
            if "plan_methods" in r:
                txt = ", ".join(f"{k} {v}" for k, v in r["plan_methods"].items())
                lines.append(
                    f"  {m}: first plan p50 {_fmt(r['first_plan_p50_ms'], 1)} ms, p95"
                    f" {_fmt(r['first_plan_p95_ms'], 1)} ms; plans by {txt}"
                )
        for gat, shares in g["gat_beats_share"].items():
            txt = ", ".join(f"{b} {100 * s:.0f}%" for b, s in shares.items())
            lines.append(f"  {gat} beats: {txt}")
    lines.append("\ntargets:")
    for t in result["targets"]:
        lines.append(f"  [{'met' if t['met'] else 'MISSED'}] {t['target']}: {_fmt(float(t['value']))}")
    lines.append(f"\nwall time {result['wall_s']} s")
    return "\n".join(lines)


def side_by_side(results: dict[str, dict[str, object]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per place (scenario or group) and method, the makespan ratio to the reference under each model."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for costs, res in results.items():
        places: dict[str, dict[str, dict[str, float]]] = dict(res.get("scenarios", {}))
        places |= {label: g["methods"] for label, g in res["groups"].items()}
        for place, rows in places.items():
            ref = rows["reference"]["makespan"]
            for method, r in rows.items():
                if "gap_mean_pct" in r:
                    ratio = 1.0 + r["gap_mean_pct"] / 100.0
                else:
                    ratio = r["makespan"] / ref if ref > 0 else float("nan")
                out.setdefault(place, {}).setdefault(method, {})[costs] = ratio
    return out


def render_side_by_side(table: dict[str, dict[str, dict[str, float]]], models: tuple[str, ...]) -> str:
    """Plain-text table of :func:`side_by_side` (groups: mean of per-instance ratios)."""
    head = "".join(f" {m:>9}" for m in models)
    lines = [f"\nmakespan / reference, by cost model:\n  {'place':<9} {'method':<10}{head}"]
    for place, rows in table.items():
        for method, by in rows.items():
            vals = "".join(f" {_fmt(by.get(m, float('nan')), 3):>9}" for m in models)
            lines.append(f"  {place:<9} {method:<10}{vals}")
    return "\n".join(lines)
