"""``coopsar bench map``: registration accuracy and speed over seeded simulated flights.

Per seed: fly both UAVs of the sapience building (VLP-16-like scans, SLAM pose noise,
:mod:`gcs.mapping.simulate`), thin each cloud to 100k points, perturb the home-pose prior by
up to 15 degrees of yaw and 1 m, and time :func:`gcs.mapping.merge.register`. The errors
are against the true relative pose of the two odometry frames. A second part seeds the
symmetric hall 90 degrees off (about uav2's origin, and about the hall's centre, which puts a
perfect but wrong fit right at the prior), where the only right answers are a refusal or a
correction.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from coopsar.scenario import Scenario, load_scenario, shipped_scenario
from gcs.mapping.merge import MergeConfig, register
from gcs.mapping.simulate import simulate_map, symmetric_hall
from gcs.mapping.transforms import F64, matrix_to_pose, pose_to_matrix, transform_error

ROT_TARGET_DEG = 0.5
TRANS_TARGET_M = 0.03
TIME_TARGET_S = 2.0


@dataclass
class BenchRow:
    """One seeded merge."""

    case: str
    seed: int
    points: tuple[int, int]
    prior_rot_err_deg: float
    prior_trans_err_m: float
    accepted: bool
    rot_err_deg: float
    trans_err_m: float
    fitness: float
    rmse_m: float
    wall_s: float
    cpu_s: float
    verdict: str
    reason: str


def perturbed_prior(truth: F64, rng: np.random.Generator, max_yaw_deg: float, max_trans: float) -> F64:
    """The true relative pose, off by a random yaw (half to full ``max_yaw_deg``) and offset."""
    x, y, z, yaw = matrix_to_pose(truth)
    d = rng.normal(size=3)
    d *= rng.uniform(0.5, 1.0) * max_trans / np.linalg.norm(d)
    dy = math.radians(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) * max_yaw_deg)
    return pose_to_matrix((x + d[0], y + d[1], z + d[2], yaw + dy))


def merge_verdict(accepted: bool, rot_err_deg: float, trans_err_m: float) -> str:
    """``refused``; ``accepted`` when within 2 degrees and 10 cm of the truth; else ``ACCEPTED WRONG``."""
    if not accepted:
        return "refused"
    return "accepted" if rot_err_deg <= 2.0 and trans_err_m <= 0.1 else "ACCEPTED WRONG"


def turned_about_centre(truth: F64, scenario: Scenario, angle_deg: float) -> F64:
    """The truth turned ``angle_deg`` about the arena's centre: where a self-similar copy of
    the building would put uav2 (a perfect, wrong fit in a symmetric hall)."""
    lo, hi = np.asarray(scenario.arena.min, float), np.asarray(scenario.arena.max, float)
    centre = np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, 0.0])
    turn = pose_to_matrix((0.0, 0.0, 0.0, math.radians(angle_deg)))
    turn[:3, 3] = centre - turn[:3, :3] @ centre
    # The truth maps uav2's frame into uav1's; uav1's frame is the world frame turned by its home.
    home1 = pose_to_matrix((*scenario.uavs[0].home.position, scenario.uavs[0].home.yaw))
    return np.linalg.inv(home1) @ turn @ home1 @ truth


def _run(case: str, scenario: Scenario, seed: int, prior_fn, cfg: MergeConfig, points: int) -> BenchRow:
    sim = simulate_map(scenario, seed, points_per_uav=points)
    truth = sim.true_relative("uav1", "uav2")
    prior = prior_fn(truth, np.random.default_rng(10_000 + seed))
    src, tgt = sim.clouds["uav2"], sim.clouds["uav1"]
    w, c = time.perf_counter(), time.process_time()
    # The view directions come with the clouds (MapBuilder.views), as in a real mission.
    res = register(src, tgt, prior, cfg, sim.views.get("uav2"), sim.views.get("uav1"))
    wall, cpu = time.perf_counter() - w, time.process_time() - c
    rot, trans = transform_error(res.transformation, truth)
    p_rot, p_trans = transform_error(prior, truth)
    verdict = merge_verdict(res.accepted, rot, trans)
    return BenchRow(
        case, seed, (len(src), len(tgt)), p_rot, p_trans, res.accepted, rot, trans, res.fitness, res.inlier_rmse,
        wall, cpu, verdict, res.reason,
    )  # fmt: skip


def run_bench(seeds: int = 10, points: int = 100_000, hall_seeds: int = 3, progress: bool = True) -> dict[str, Any]:
    """Run both parts and return rows plus a summary (what ``--json`` prints)."""
    import os

    # Load the libraries the merge uses before timing it (open3d alone takes ~1.3 s to
    # import): a server imports them once, and the bench times the merge, not the import.
    import open3d  # noqa: F401
    import scipy.fft
    import scipy.spatial  # noqa: F401

    load_start = os.getloadavg()[0]
    cfg = MergeConfig()
    sap = load_scenario(shipped_scenario("sapience"))
    rows: list[BenchRow] = []
    for seed in range(seeds):
        rows.append(_run("sapience", sap, seed, lambda t, r: perturbed_prior(t, r, 15.0, 1.0), cfg, points))
        if progress:
            _progress(rows[-1])
    hall = symmetric_hall()
    for seed in range(hall_seeds):
        rows.append(_run("hall-90deg", hall, seed, lambda t, r: t @ _yaw90(r), cfg, points))
        if progress:
            _progress(rows[-1])
    for seed in range(hall_seeds):
        rows.append(_run("hall-copy", hall, seed, lambda t, r: _turn_about_centre(t, r, hall), cfg, points))
        if progress:
            _progress(rows[-1])
    sap_rows = [r for r in rows if r.case == "sapience"]
    hall_rows = [r for r in rows if r.case != "sapience"]
    ok = [r for r in sap_rows if r.accepted]
    summary = {
        "seeds": seeds,
        "accepted": len(ok),
        "rot_err_deg_max": max((r.rot_err_deg for r in sap_rows), default=math.nan),
        "rot_err_deg_mean": statistics.fmean(r.rot_err_deg for r in sap_rows) if sap_rows else math.nan,
        "trans_err_m_max": max((r.trans_err_m for r in sap_rows), default=math.nan),
        "trans_err_m_mean": statistics.fmean(r.trans_err_m for r in sap_rows) if sap_rows else math.nan,
        "wall_s_max": max((r.wall_s for r in sap_rows), default=math.nan),
        "wall_s_median": statistics.median(r.wall_s for r in sap_rows) if sap_rows else math.nan,
        "cpu_s_max": max((r.cpu_s for r in sap_rows), default=math.nan),
        "hall_accepted_wrong": sum(r.verdict == "ACCEPTED WRONG" for r in hall_rows),
        "hall_refused": sum(r.verdict == "refused" for r in hall_rows),
        "hall_corrected": sum(r.verdict == "accepted" for r in hall_rows),
        "load_average_start_end": [load_start, os.getloadavg()[0]],
        "cpu_count": os.cpu_count(),
        "targets": {"rot_err_deg": ROT_TARGET_DEG, "trans_err_m": TRANS_TARGET_M, "wall_s": TIME_TARGET_S},
    }
    summary["pass"] = bool(
        len(ok) == seeds
        and summary["rot_err_deg_max"] <= ROT_TARGET_DEG
        and summary["trans_err_m_max"] <= TRANS_TARGET_M
        and summary["wall_s_max"] <= TIME_TARGET_S
        and summary["hall_accepted_wrong"] == 0
    )
    return {"rows": [asdict(r) for r in rows], "summary": summary}


def _turn_about_centre(truth: F64, rng: np.random.Generator, hall: Scenario) -> F64:
    """The truth turned +-90 degrees about the hall's centre: a perfect, wrong fit at the prior."""
    return turned_about_centre(truth, hall, float(rng.choice([90.0, -90.0])))


def _yaw90(rng: np.random.Generator) -> F64:
    return pose_to_matrix((0.0, 0.0, 0.0, math.radians(float(rng.choice([90.0, -90.0])))))


def _progress(r: BenchRow) -> None:
    import sys

    print(f"  {r.case} seed {r.seed}: {r.verdict} in {r.wall_s:.2f} s", file=sys.stderr, flush=True)


def format_table(report: dict[str, Any]) -> str:
    """The bench as a fixed-width table with a summary line."""
    head = (
        f"{'case':<11} {'seed':>4} {'points':>13} {'prior err':>14} {'result':<15} {'rot err':>8} "
        f"{'trans err':>9} {'fitness':>7} {'rmse':>6} {'wall s':>6} {'cpu s':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in report["rows"]:
        lines.append(
            f"{r['case']:<11} {r['seed']:>4} {r['points'][0]:>6}/{r['points'][1]:<6} "
            f"{r['prior_rot_err_deg']:>6.1f}d/{r['prior_trans_err_m']:>5.2f}m {r['verdict']:<15} "
            f"{r['rot_err_deg']:>7.3f}d {100 * r['trans_err_m']:>7.2f}cm {r['fitness']:>7.3f} "
            f"{100 * r['rmse_m']:>4.1f}cm {r['wall_s']:>6.2f} {r['cpu_s']:>6.2f}"
        )
    s = report["summary"]
    lines.append("-" * len(head))
    lines.append(
        f"sapience: {s['accepted']}/{s['seeds']} accepted; rotation error max {s['rot_err_deg_max']:.3f} deg "
        f"(target {ROT_TARGET_DEG}), mean {s['rot_err_deg_mean']:.3f}; translation error max "
        f"{100 * s['trans_err_m_max']:.2f} cm (target {100 * TRANS_TARGET_M:.0f}), "
        f"mean {100 * s['trans_err_m_mean']:.2f}; "
        f"wall max {s['wall_s_max']:.2f} s, median {s['wall_s_median']:.2f} s (target {TIME_TARGET_S}); "
        f"cpu max {s['cpu_s_max']:.2f} s"
    )
    lines.append(
        f"symmetric hall, prior 90 deg off (about uav2's origin: hall-90deg; about the hall's centre, a perfect "
        f"wrong fit at the prior: hall-copy): {s['hall_refused']} refused, {s['hall_corrected']} corrected, "
        f"{s['hall_accepted_wrong']} accepted wrong"
    )
    la = s["load_average_start_end"]
    lines.append(
        f"machine: {s['cpu_count']} cores, 1-min load average {la[0]:.1f} at start, {la[1]:.1f} at end "
        "(wall times include waiting for the CPU; cpu s is this process's own CPU time, all threads)"
    )
    lines.append(f"overall: {'PASS' if s['pass'] else 'FAIL'}")
    reasons = [f"  {r['case']} seed {r['seed']}: {r['reason']}" for r in report["rows"] if r["reason"]]
    if reasons:
        lines.append("refusal reasons:")
        lines += reasons
    return "\n".join(lines)
