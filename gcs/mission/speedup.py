"""``coopsar bench mapping``: the cooperative speed-up of the mapping mission, measured end to end.

For each scenario it flies the mapping mission twice with the full system (GCS, SITL
vehicles, agents over their real links), once with the scenario's first UAV alone and
once with all of them, with the same code, policy, allocator and speed factor, one run
after the other so that both see the same machine. It reports two times per run:

* ``tasks done``: mission start to the last task done. For mapping this is when the last
  node was scanned, i.e. when the map is complete (the paper's "mapping task was completed
  in 134 s, whereas the same task using a single UAV took 287 s").
* ``mission``: mission start until every UAV is back at its final node, return flight
  included.

The graph columns give the distances the ground station planned (the longest UAV's), and
``bound`` the best any allocator could do on the same graph: the exact min-max split of
the tasks into open paths (tasks done) and into tours ending at each UAV's final node
(mission), from :func:`minmax_split`. The ratio of the bounds shows how much of a miss is
the allocation's and how much the building's (two UAVs whose homes are side by side cannot
halve a tour that must come back).

It lives in ``gcs`` because the bound is the allocation's exact solver
(:func:`gcs.allocation.reference.held_karp`); the flights go through
:mod:`coopsar.demo.runner` like the demo's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsar.graph import WaypointGraph
from coopsar.scenario import MappingMission, Scenario, load_scenario
from gcs.allocation.reference import held_karp


@dataclass
class SpeedupRun:
    """One mapping run of the benchmark."""

    scenario: str
    uavs: int
    state: str
    tasks_done: int
    tasks_total: int
    tasks_done_s: float | None
    mission_s: float | None
    makespan_graph_m: float
    flown_max_m: float
    collisions: int
    policy: str


def _subset_lengths(dist: NDArray[np.float64], start: int, tasks: list[int], end: int | None) -> NDArray[np.float64]:
    """Shortest path from ``start`` through every subset of ``tasks`` (then to ``end`` if given), by subset mask."""
    f, _ = held_karp(dist[start, tasks], dist[np.ix_(tasks, tasks)])
    tail = np.zeros(len(tasks)) if end is None else dist[tasks, end]
    best = (f + tail[None, :]).min(axis=1)
    best[0] = 0.0 if end is None else dist[start, end]
    return best


def minmax_split(scenario: Scenario, n_uavs: int, closed: bool) -> float | None:
    """Exact min-max route length of the first mapping mission with the first ``n_uavs`` UAVs.

    Open paths end at the last task; closed ones at each UAV's final node (home, or the
    mission's ``final_nodes``). Exact for one or two UAVs (subset DP, up to 16 tasks);
    ``None`` beyond.
    """
    mission = next((m for m in scenario.missions if isinstance(m, MappingMission)), None)
    graph = WaypointGraph(scenario)
    tasks_ids = (mission.tasks if mission and mission.tasks else None) or scenario.task_ids()
    if n_uavs > 2 or len(tasks_ids) > 16:
        return None
    uavs = [u.id for u in scenario.uavs[:n_uavs]]
    tasks = [graph.index[t] for t in tasks_ids]
    tables = []
    for u in uavs:
        start = graph.index[graph.home_node(u)]
        end = None
        if closed:
            final = mission.final_nodes.get(u) if mission else None
            end = graph.index[final] if final else start
            if mission is not None and not mission.return_home and not final:
                end = None
        tables.append(_subset_lengths(graph.dist, start, tasks, end))
    full = (1 << len(tasks)) - 1
    if n_uavs == 1:
        return float(tables[0][full])
    return float(min(max(tables[0][s], tables[1][full ^ s]) for s in range(full + 1)))


def time_bound(scenario: Scenario, n_uavs: int) -> float | None:
    """Exact min-max time, seconds, of the first mapping mission as open paths with the first
    ``n_uavs`` UAVs, under the ``time`` cost model the server plans with (cruise and climb
    speeds, pass-through dwell at each task, each UAV's take-off from its home): the
    yardstick of issue 22's speed-up target, which a bound in graph metres is not once the
    plan balances seconds. ``None`` above
    :func:`~gcs.allocation.reference.exact_limit`.
    """
    from gcs.allocation.instance import from_scenario
    from gcs.allocation.reference import exact_limit, solve_exact

    inst = from_scenario(scenario, costs="time")
    if inst.n_tasks > exact_limit(n_uavs):
        return None
    n = inst.n_uavs
    return float(solve_exact(inst.dist[:n_uavs, n:], inst.dist[n:, n:]).makespan)


TIME_BOUND_POINTS = 0.05
"""Issue 22's target: the team's ratio to the lone UAV at most this far above the time bound's."""


def _run_one(scenario: str, uavs: int, policy: str, speed: float, allocator: str | None, run_dir: Path) -> SpeedupRun:
    from coopsar.demo.runner import Demo, DemoConfig

    cfg = DemoConfig(
        scenario=scenario,
        uavs=uavs,
        missions=("mapping",),
        speed=speed,
        policy=policy,
        allocator=allocator,
        run_dir=run_dir,
        quiet=True,
    )
    report = Demo(cfg, out=lambda _s: None).run()
    m = report.missions[0] if report.missions else None
    if m is None:
        return SpeedupRun(scenario, uavs, "not started", 0, 0, None, None, 0.0, 0.0, 0, report.policy)
    return SpeedupRun(
        scenario=scenario,
        uavs=uavs,
        state=m.state,
        tasks_done=m.tasks_done,
        tasks_total=m.tasks_total,
        tasks_done_s=m.tasks_done_s,
        mission_s=m.duration_s,
        makespan_graph_m=max((u.graph_distance_m for u in m.uavs), default=0.0),
        flown_max_m=max((u.flown_distance_m for u in m.uavs), default=0.0),
        collisions=m.collisions,
        policy=report.policy,
    )


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else round(a / b, 4)


def run(
    scenarios: tuple[str, ...] = ("sapience", "demo"),
    policy: str = "learned",
    speed: float = 1.0,
    allocator: str | None = None,
    run_dir: Path = Path("runs/bench/mapping"),
) -> dict[str, Any]:
    """Fly 1-UAV and all-UAV mapping on each scenario; the figures and ratios as one dict."""
    from coopsar.demo.runner import resolve_scenario

    out: dict[str, Any] = {
        "policy": policy,
        "speed": speed,
        "allocator": allocator or "server default",
        "scenarios": {},
    }
    for name in scenarios:
        sc = load_scenario(resolve_scenario(name))
        n_all = len(sc.uavs)
        runs = {
            n: _run_one(name, n, policy, speed, allocator, run_dir / f"{Path(name).stem}-{n}uav") for n in (1, n_all)
        }
        one, team = runs[1], runs[n_all]
        bounds = {
            n: {"open": minmax_split(sc, n, closed=False), "closed": minmax_split(sc, n, closed=True)} for n in runs
        }
        seconds = {n: time_bound(sc, n) for n in runs}
        out["scenarios"][sc.name] = {
            "runs": {str(n): r.__dict__ for n, r in runs.items()},
            "bounds_m": {str(n): b for n, b in bounds.items()},
            "bounds_time_s": {str(n): b for n, b in seconds.items()},
            "ratio_time_bound": _ratio(seconds[n_all], seconds[1]),
            "ratio_tasks_done": _ratio(team.tasks_done_s, one.tasks_done_s),
            "ratio_mission": _ratio(team.mission_s, one.mission_s),
            "ratio_bound_open": _ratio(bounds[n_all]["open"], bounds[1]["open"]),
            "ratio_bound_closed": _ratio(bounds[n_all]["closed"], bounds[1]["closed"]),
            # Graph metres the lone UAV flew over the best closed route: well above 1, its
            # slow run flatters the team's ratio.
            "one_uav_route_vs_bound": _ratio(one.makespan_graph_m, bounds[1]["closed"]),
            "target": 0.5,
        }
    return out


def _f(v: float | None, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def render(result: dict[str, Any]) -> str:
    """The benchmark's table."""
    lines = [
        f"mapping speed-up: policy {result['policy']}, speed x{result['speed']:g}, allocator {result['allocator']}",
        f"{'scenario':<10} {'uavs':>4} {'state':<10} {'tasks':>6} {'done s':>7} {'mission s':>9} "
        f"{'graph m':>8} {'flown m':>8} {'bound open':>10} {'bound closed':>12} {'coll':>4}",
    ]
    for name, s in result["scenarios"].items():
        for n, r in s["runs"].items():
            b = s["bounds_m"][n]
            lines.append(
                f"{name:<10} {n:>4} {r['state']:<10} {r['tasks_done']:>2}/{r['tasks_total']:<3} "
                f"{_f(r['tasks_done_s']):>7} {_f(r['mission_s']):>9} {r['makespan_graph_m']:>8.1f} "
                f"{r['flown_max_m']:>8.1f} {_f(b['open'], 2):>10} {_f(b['closed'], 2):>12} {r['collisions']:>4}"
            )
        pct = [
            ("tasks done", s["ratio_tasks_done"]),
            ("mission", s["ratio_mission"]),
            ("bound open", s["ratio_bound_open"]),
            ("bound closed", s["ratio_bound_closed"]),
        ]
        text = ", ".join(f"{k} {'-' if v is None else f'{100 * v:.1f}%'}" for k, v in pct)
        met = s["ratio_tasks_done"] is not None and s["ratio_tasks_done"] <= s["target"]
        waste = s.get("one_uav_route_vs_bound")
        fair = waste is None or waste <= 1.25
        verdict = ("met" if met else "MISSED") if fair else "not judged"
        lines.append(f"{'':<10} team/1-UAV: {text} (target <= 50% on tasks done: {verdict})")
        tb = s.get("ratio_time_bound")
        if tb is not None and s["ratio_tasks_done"] is not None:
            gap = 100 * (s["ratio_tasks_done"] - tb)
            ok = "met" if gap <= 100 * TIME_BOUND_POINTS else "MISSED"
            secs = " / ".join(f"{n} UAV {_f(b)} s" for n, b in s["bounds_time_s"].items())
            lines.append(
                f"{'':<10} time bound {100 * tb:.1f}% ({secs}): tasks done {gap:+.1f} points "
                f"(target <= +{100 * TIME_BOUND_POINTS:.0f}: {ok})"
            )
        if not fair:
            lines.append(
                f"{'':<10} warning: the lone UAV flew {waste:.2f}x the best route's graph metres; "
                "its slow run flatters the ratio"
            )
    return "\n".join(lines)
