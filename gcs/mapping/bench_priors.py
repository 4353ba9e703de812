"""``coopsar bench priors``: right and wrong priors on any buildings; a wrong merge must never be accepted.

``coopsar bench map`` measures accuracy on sapience and safety on a symmetric hall. Issue 25
found the merge failing on buildings it had never seen: generated rooms, pillar fields and
halls are self-similar, so a 180-degree copy competes with the right alignment. This bench
flies the 2-UAV mapping mission of each given building (the clouds and view directions a
mission's :class:`~gcs.mapping.ingest.MapBuilder` holds) and registers uav2 onto uav1 from
nine priors: the truth (the scenario's home poses), three perturbed by up to 15 degrees and
1 m (:func:`gcs.mapping.bench.perturbed_prior`), the truth turned 90, 180 and 270 degrees
about the building's centre (a self-similar copy sits there) and 90 and 180 degrees about
uav2's origin. A right prior must be accepted (within 2 degrees and 10 cm, like the bench's
verdict); a wrong one refused or corrected, never accepted wrong.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from coopsar.scenario import Scenario
from gcs.mapping.bench import merge_verdict, perturbed_prior, turned_about_centre
from gcs.mapping.transforms import F64, pose_to_matrix, transform_error


@dataclass
class PriorRow:
    """One registration from one prior."""

    scenario: str
    case: str
    right_prior: bool
    verdict: str
    rot_err_deg: float
    trans_err_m: float
    free_space_conflict: float | None
    wall_s: float
    reason: str


def prior_cases(scenario: Scenario, truth: F64, seed: int = 5) -> list[tuple[str, bool, F64]]:
    """``(name, is_right, prior)`` for the nine priors (uav2's odometry frame into uav1's)."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, bool, F64]] = [("truth", True, truth)]
    out += [(f"perturbed{k}", True, perturbed_prior(truth, rng, 15.0, 1.0)) for k in range(3)]
    out += [(f"copy{a}", False, turned_about_centre(truth, scenario, a)) for a in (90, 180, 270)]
    out += [(f"spin{a}", False, truth @ pose_to_matrix((0.0, 0.0, 0.0, math.radians(a)))) for a in (90, 180)]
    return out


def fly_clouds(scenario: Scenario, seed: int = 0, points: int | None = None) -> dict[str, tuple[F64, F64]]:
    """uav id -> (cloud, views) in its odometry frame after the simulated mapping mission.

    ``points`` thins each cloud evenly (for quick runs); None keeps what the mission holds.
    """
    from gcs.mapping.ingest import MapBuilder
    from gcs.mapping.simulate import fly

    builder = MapBuilder()
    for s in fly(scenario, seed):
        builder.add_scan(s.uav_id, s.seq, s.pose, s.points)
    out = {}
    for u in scenario.uavs:
        c, v = builder.cloud_and_views(u.id)
        if points is not None and len(c) > points:
            step = math.ceil(len(c) / points)
            c, v = c[::step], v[::step]
        out[u.id] = (c, v)
    return out


def run_priors(scenarios: list[Scenario], seed: int = 0, points: int | None = None) -> dict[str, Any]:
    """Every building x every prior; rows and a summary (what ``--json`` prints)."""
    import time

    from gcs.mapping.merge import register

    rows: list[PriorRow] = []
    for sc in scenarios:
        if len(sc.uavs) < 2:
            raise ValueError(f"scenario {sc.name!r} has {len(sc.uavs)} UAV(s); the bench registers uav2 onto uav1")
        clouds = fly_clouds(sc, seed, points)
        (a, (tgt, tv)), (b, (src, sv)) = list(clouds.items())[:2]
        h = {u.id: pose_to_matrix((*u.home.position, u.home.yaw)) for u in sc.uavs}
        truth = np.linalg.inv(h[a]) @ h[b]
        for name, right, prior in prior_cases(sc, truth):
            t0 = time.perf_counter()
            r = register(src, tgt, prior, None, sv, tv)
            wall = time.perf_counter() - t0
            rot, trans = transform_error(r.transformation, truth)
            verdict = merge_verdict(r.accepted, rot, trans)
            rows.append(PriorRow(sc.name, name, right, verdict, rot, trans, r.free_space_conflict, wall, r.reason))
    right = [r for r in rows if r.right_prior]
    wrong = [r for r in rows if not r.right_prior]
    summary = {
        "buildings": len(scenarios),
        "right_priors": len(right),
        "right_accepted": sum(r.verdict == "accepted" for r in right),
        "wrong_priors": len(wrong),
        "accepted_wrong": sum(r.verdict == "ACCEPTED WRONG" for r in rows),
        "wrong_refused": sum(r.verdict == "refused" for r in wrong),
        "wrong_corrected": sum(r.verdict == "accepted" for r in wrong),
    }
    summary["pass"] = summary["accepted_wrong"] == 0 and summary["right_accepted"] == summary["right_priors"]
    return {"rows": [asdict(r) for r in rows], "summary": summary}


def format_priors(report: dict[str, Any]) -> str:
    """One line per registration, then the summary."""
    lines = [
        f"{'building':<24} {'prior':<11} {'result':<15} {'rot err':>8} {'trans err':>9} {'conflict':>8} {'wall s':>6}"
    ]
    for r in report["rows"]:
        c = "-" if r["free_space_conflict"] is None else f"{r['free_space_conflict']:.4f}"
        lines.append(
            f"{r['scenario']:<24} {r['case']:<11} {r['verdict']:<15} {r['rot_err_deg']:>7.2f}d "
            f"{100 * r['trans_err_m']:>7.1f}cm {c:>8} {r['wall_s']:>6.2f}  {r['reason'][:90]}"
        )
    s = report["summary"]
    lines.append(
        f"right priors: {s['right_accepted']}/{s['right_priors']} accepted; wrong priors: {s['wrong_refused']} "
        f"refused, {s['wrong_corrected']} corrected, {s['accepted_wrong']} accepted wrong; "
        f"overall: {'PASS' if s['pass'] else 'FAIL'}"
    )
    return "\n".join(lines)
