"""``coopsar eval targets``: fly the mapping mission in simulation, search, score against the truth.

The flight is the simulated 2-UAV mapping mission (:func:`gcs.mapping.simulate.fly`: each
UAV's route, its VLP-16 scans and SLAM poses as the link delivers them, and, unless
``depth`` is off, its depth-camera frames, made by the function the onboard agent sends
with). The scans of all UAVs are replayed in mission-time order (scan ``k`` of a UAV at
``k * spacing / speed``) into one :class:`gcs.mapping.ingest.SensorClouds`, which routes
them by sensor as the server's :class:`gcs.clouds.MissionClouds` does; every ``period``
seconds the live search (:class:`gcs.search.live.LiveSearch`) runs on the clouds that have
grown, both sensors, as the server does. At the end the LiDAR clouds are merged
(:func:`gcs.mapping.posegraph.merge_fleet`) and the merged map, with each registered UAV's
depth points placed by its merge transform (:func:`gcs.search.live.with_depth`), is
searched (timed: the issue's "detection on the final map"). Scoring, in the competition's style: each scenario
target is matched to at most one reported target within :data:`MATCH_RADIUS` (nearest
first); matched targets are found (kind right or not), unmatched reports are false
positives, unmatched targets are misses; the localisation error is the 3-D distance of
the reported position (footprint centre on its support) from the scenario's; the time to
first detection is the mission time at which the matched track first appeared.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from coopsar.depthcloud import DepthPointsConfig
from coopsar.scenario import Scenario
from gcs.mapping.ingest import SensorClouds
from gcs.mapping.mission import home_priors
from gcs.mapping.posegraph import merge_fleet
from gcs.mapping.transforms import apply
from gcs.search.fusion import Track
from gcs.search.live import LiveSearch, with_depth

#: A report within this distance of a target (and nearer than any other) has found it, m.
MATCH_RADIUS = 0.5

#: The issue's figures: the shipped building, unseen layouts, and the final-map search time.
SAPIENCE_TARGETS = {"found_all": True, "false_positives": 0, "max_error_m": 0.15, "mean_error_m": 0.10}
UNSEEN_TARGETS = {"found_fraction": 0.9, "false_positives": 1}
FINAL_SECONDS = 2.0


def fly_and_search(
    scenario: Scenario, seed: int = 0, period: float = 5.0, scan_spacing: float = 0.3, depth: bool = True
) -> dict:
    """Fly, search live and on the final map; return the tracks and timings (not yet scored).

    ``depth``: the UAVs also send depth-camera points (:class:`coopsar.depthcloud.DepthPointsConfig`
    defaults, as the agent does) and the search uses them; off: LiDAR only.
    """
    from gcs.mapping.simulate import fly

    stream = DepthPointsConfig() if depth else None
    scans = sorted(fly(scenario, seed, scan_spacing=scan_spacing, depth=stream), key=lambda s: (s.t, s.seq))
    priors = home_priors(scenario)
    clouds = SensorClouds()
    builder = clouds.lidar
    live = LiveSearch(scenario, priors)
    next_t, t = period, 0.0
    for s in scans:
        t = s.t
        if t >= next_t:
            live.step(builder, t, clouds.depth if depth else None)
            next_t = t + period
        clouds.add_scan(s.sensor, s.uav_id, s.seq, s.pose, s.points)
    live.step(builder, t, clouds.depth if depth else None)
    live_s = sum(d for _, d in live.timing.passes)
    ids = [u.id for u in scenario.uavs if builder.point_count(u.id) > 0]
    both = {u: builder.cloud_and_views(u) for u in ids}
    lidar = {u: c for u, (c, _) in both.items()}
    fleet = merge_fleet(lidar, {u: priors[u] for u in ids}, ids[0], views={u: v for u, (_, v) in both.items()})
    reg = [u for u in ids if fleet.frames[u].registered]
    pts = np.concatenate([apply(fleet.frames[u].pose, both[u][0]) for u in reg])
    views = np.concatenate([both[u][1] @ fleet.frames[u].pose[:3, :3].T for u in reg])
    map_points = int(pts.shape[0])
    poses = {u: fleet.frames[u].pose for u in reg}
    t0 = time.perf_counter()
    pts, views, ranges = with_depth(pts, views, clouds.depth if depth else None, poses, reg)
    live.final(pts, views, t, covered=reg, ranges=ranges)
    final_s = time.perf_counter() - t0
    return {
        "tracks": live.tracker.current(),
        "sensors": ["lidar", "depth"] if depth else ["lidar"],
        "mission_s": t,
        "scans": sum(1 for s in scans if s.sensor == 0),
        "depth_frames": sum(1 for s in scans if s.sensor != 0),
        "registered": reg,
        "map_points": map_points,
        "final_points": int(pts.shape[0]),
        "final_detect_s": final_s,
        "live_passes": len(live.timing.passes) - 1,
        "live_detect_s": live_s,
    }


def score(scenario: Scenario, tracks: list[Track]) -> dict[str, Any]:
    """Match reports to the scenario's targets and count, per kind and in all."""
    pairs = sorted(
        (math.dist(tr.position, tg.position), i, j)
        for i, tg in enumerate(scenario.targets)
        for j, tr in enumerate(tracks)
        if math.dist(tr.position, tg.position) <= MATCH_RADIUS
    )
    match: dict[int, int] = {}
    used: set[int] = set()
    for _, i, j in pairs:
        if i not in match and j not in used:
            match[i] = j
            used.add(j)
    per_target = []
    for i, tg in enumerate(scenario.targets):
        row: dict[str, Any] = {"id": tg.id, "kind": tg.kind, "position": list(tg.position), "found": i in match}
        if i in match:
            tr = tracks[match[i]]
            row |= {
                "report": tr.id,
                "reported_kind": tr.kind,
                "kind_right": tr.kind == tg.kind,
                "error_m": round(math.dist(tr.position, tg.position), 4),
                "first_detection_s": round(tr.first_seen, 1),
                "seen_by": tr.seen_by,
                "confidence": round(tr.confidence, 3),
            }
        per_target.append(row)
    false_pos = [tracks[j].to_json() for j in range(len(tracks)) if j not in used]
    kinds: dict[str, dict[str, int]] = {}
    blank = {"targets": 0, "found": 0, "kind_right": 0, "missed": 0, "false_positives": 0}
    for row in per_target:
        k = kinds.setdefault(row["kind"], dict(blank))
        k["targets"] += 1
        k["found"] += int(row["found"])
        k["missed"] += int(not row["found"])
        k["kind_right"] += int(row.get("kind_right", False))
    for fp in false_pos:
        kinds.setdefault(fp["kind"], dict(blank))
        kinds[fp["kind"]]["false_positives"] += 1
    errors = [r["error_m"] for r in per_target if r["found"]]
    n = len(per_target)
    return {
        "targets": n,
        "found": len(errors),
        "found_fraction": len(errors) / n if n else 1.0,
        "kind_right": sum(int(r.get("kind_right", False)) for r in per_target),
        "false_positives": len(false_pos),
        "missed": n - len(errors),
        "mean_error_m": float(np.mean(errors)) if errors else None,
        "max_error_m": float(np.max(errors)) if errors else None,
        "per_kind": kinds,
        "per_target": per_target,
        "false_positive_reports": false_pos,
    }


def evaluate(scenario: Scenario, seed: int = 0, period: float = 5.0, depth: bool = True) -> dict[str, Any]:
    """One scenario's full record: the flight, the score, and the issue's checks (``depth``:
    see :func:`fly_and_search`)."""
    run = fly_and_search(scenario, seed, period, depth=depth)
    sc = score(scenario, run.pop("tracks"))
    checks: dict[str, bool] = {}
    if scenario.name == "sapience":
        checks["found_all"] = sc["found"] == sc["targets"]
        checks["no_false_positives"] = sc["false_positives"] == 0
        checks["kind_right_all"] = sc["kind_right"] == sc["targets"]
        checks["max_error"] = sc["max_error_m"] is not None and sc["max_error_m"] <= SAPIENCE_TARGETS["max_error_m"]
        checks["mean_error"] = sc["mean_error_m"] is not None and sc["mean_error_m"] <= SAPIENCE_TARGETS["mean_error_m"]
        checks["final_detect_time"] = run["final_detect_s"] <= FINAL_SECONDS
    else:
        checks["found_fraction"] = sc["found_fraction"] >= UNSEEN_TARGETS["found_fraction"]
        checks["false_positives"] = sc["false_positives"] <= UNSEEN_TARGETS["false_positives"]
    return {"scenario": scenario.name, "seed": seed, **run, **sc, "checks": checks, "pass": all(checks.values())}


def format_table(records: list[dict[str, Any]]) -> str:
    """The human report: one block per scenario, one line per target."""
    lines = []
    for r in records:
        lines.append(
            f"{r['scenario']} (seed {r['seed']}): found {r['found']}/{r['targets']}, kind right {r['kind_right']}, "
            f"false positives {r['false_positives']}, missed {r['missed']}, "
            f"error mean {_m(r['mean_error_m'])} max {_m(r['max_error_m'])}; final-map detection "
            f"{r['final_detect_s']:.2f} s on {r['final_points']} points ({'+'.join(r['sensors'])}); "
            f"mission {r['mission_s']:.0f} s, registered {','.join(r['registered'])}"
        )
        lines.append(f"  {'target':<12} {'kind':<10} {'found':<6} {'as':<10} {'error m':>8} {'first s':>8}  seen by")
        for t in r["per_target"]:
            if t["found"]:
                lines.append(
                    f"  {t['id']:<12} {t['kind']:<10} {'yes':<6} {t['reported_kind']:<10} {t['error_m']:>8.3f} "
                    f"{t['first_detection_s']:>8.1f}  {','.join(t['seen_by']) or 'final map'}"
                )
            else:
                lines.append(f"  {t['id']:<12} {t['kind']:<10} {'MISSED':<6}")
        for fp in r["false_positive_reports"]:
            lines.append(f"  false positive: {fp['kind']} at {fp['position']} (confidence {fp['confidence']})")
        for kind, k in sorted(r["per_kind"].items()):
            lines.append(
                f"  {kind:<10} found {k['found']}/{k['targets']} (kind right {k['kind_right']}), "
                f"false positives {k['false_positives']}, missed {k['missed']}"
            )
        lines.append("  checks: " + ", ".join(f"{k} {'ok' if v else 'FAIL'}" for k, v in r["checks"].items()))
    return "\n".join(lines)


def _m(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f} m"
