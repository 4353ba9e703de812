"""``coopsar map merge|eval|simulate``, ``coopsar bench map`` and ``coopsar bench priors``.

Handlers import numpy, open3d and the mapping modules inside themselves, so registering
them keeps ``coopsar --help`` fast.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand(
        "map",
        "merge",
        "register cloud B onto cloud A (any PLY/PCD files) from a prior, and write the merged cloud",
        _merge,
    )
    p.add_argument("a", help="reference cloud (PLY or PCD): the output frame")
    p.add_argument("b", help="cloud to move onto A")
    p.add_argument(
        "--prior",
        required=True,
        help="approximate pose of B's frame in A's frame: x,y,z,yaw (metres, yaw in degrees CCW)",
    )
    p.add_argument("-o", "--output", help="merged cloud to write (.ply or .pcd); default: nothing written")
    p.add_argument("--voxel", type=float, default=0.05, help="finest voxel size in the clouds' units (default 0.05)")
    p.add_argument("--dof", type=int, choices=(4, 6), default=4, help="4: x,y,z,yaw (gravity-aligned); 6: full")
    p.add_argument("--max-yaw", type=float, default=20.0, help="largest yaw correction accepted, degrees")
    p.add_argument(
        "--max-shift", type=float, default=None, help="largest shift of B's origin accepted (default 30 x voxel)"
    )
    p.add_argument(
        "--oriented",
        action="store_true",
        help="the files' normals are view directions (towards the sensor that saw each point, as in stored "
        "mission maps): orient the registration's normals with them",
    )
    p.add_argument("--force", action="store_true", help="write the output even when the merge is refused")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")

    p = cli.subcommand("map", "eval", "print the accuracy figures of a stored mission map", _eval)
    p.add_argument("mission", help="map directory, or a mission id (with --data-dir)")
    p.add_argument("--data-dir", type=Path, default=Path("runs/gcs/data"), help="server data dir (maps/<id>/ inside)")
    p.add_argument("--json", action="store_true")

    p = cli.subcommand(
        "map", "simulate", "fly a simulated mapping mission and store its merged map like a real mission", _simulate
    )
    p.add_argument("--scenario", default="sapience", help="shipped scenario name or JSON path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mission", default="sim-mapping", help="mission id (directory name)")
    p.add_argument("--data-dir", type=Path, default=Path("runs/gcs/data"))
    p.add_argument("--voxel", type=float, default=0.05, help="ingest voxel size, metres")

    p = cli.subcommand("bench", "map", "merge accuracy and time over seeded simulated flights", _bench)
    p.add_argument("--seeds", type=int, default=10, help="sapience seeds (default 10)")
    p.add_argument("--hall-seeds", type=int, default=3, help="symmetric-hall seeds with a 90-degree-off prior")
    p.add_argument("--points", type=int, default=100_000, help="points per UAV cloud")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")

    p = cli.subcommand(
        "bench",
        "priors",
        "register uav2 onto uav1 of each building from right and wrong priors: never accept a wrong merge",
        _priors,
    )
    p.add_argument("--scenario", action="append", help="shipped scenario name or JSON path (repeat; default: sapience)")
    p.add_argument("--seed", type=int, default=0, help="seeds the sensor noise and SLAM errors")
    p.add_argument("--points", type=int, default=None, help="thin each UAV cloud to this many points (default: all)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")


def _merge(args: argparse.Namespace) -> int:
    import numpy as np

    from gcs.mapping.export import read_cloud, read_normals, uav_colour, write_cloud
    from gcs.mapping.merge import MergeConfig, register
    from gcs.mapping.transforms import apply, matrix_to_pose, parse_pose, pose_to_matrix

    try:
        prior = pose_to_matrix(parse_pose(args.prior))
        if not (args.voxel > 0 and math.isfinite(args.voxel)):
            raise ValueError(f"--voxel must be a positive number, got {args.voxel}")
        a, b = read_cloud(args.a), read_cloud(args.b)
        views_a = views_b = None
        if args.oriented:
            views_a, views_b = read_normals(args.a), read_normals(args.b)
            missing = [f for f, v in ((args.a, views_a), (args.b, views_b)) if v is None]
            if missing:
                raise ValueError(f"--oriented: {', '.join(missing)} store no normals")
        if args.output and Path(args.output).suffix.lower() not in (".ply", ".pcd"):
            raise ValueError(f"--output {args.output}: must end in .ply or .pcd")
    except (ValueError, FileNotFoundError) as exc:
        print(f"coopsar map merge: {exc}", file=sys.stderr)
        return 2
    shift = args.max_shift if args.max_shift is not None else 30.0 * args.voxel
    cfg = MergeConfig.for_voxel(
        args.voxel, dof=args.dof, max_yaw_correction_deg=args.max_yaw, max_translation_correction=shift
    )
    try:
        res = register(b, a, prior, cfg, views_b, views_a)
    except ValueError as exc:
        print(f"coopsar map merge: {exc}", file=sys.stderr)
        return 2
    x, y, z, yaw = matrix_to_pose(res.transformation)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        print(f"A: {args.a} ({len(a)} points)   B: {args.b} ({len(b)} points)")
        print(f"{'':<20}{'x':>10}{'y':>10}{'z':>10}{'yaw deg':>10}")
        px, py, pz, pyaw = matrix_to_pose(prior)
        print(f"{'prior':<20}{px:>10.4f}{py:>10.4f}{pz:>10.4f}{math.degrees(pyaw):>10.3f}")
        print(f"{'registered':<20}{x:>10.4f}{y:>10.4f}{z:>10.4f}{math.degrees(yaw):>10.3f}")
        print(
            f"fitness {res.fitness:.3f} (share of B within {100 * res.inlier_distance:.1f} cm of A), inlier RMSE "
            f"{100 * res.inlier_rmse:.2f} cm, method {res.method}, correction {res.correction_yaw_deg:.2f} deg / "
            f"{res.correction_translation:.3f}, {res.timings.get('total', 0.0):.2f} s"
        )
        print("ACCEPTED" if res.accepted else f"REFUSED: {res.reason}")
    if args.output and (res.accepted or args.force):
        moved = apply(res.transformation, b)
        pts = np.concatenate([a, moved])
        cols = np.concatenate([np.broadcast_to(uav_colour(0), a.shape), np.broadcast_to(uav_colour(1), moved.shape)])
        write_cloud(args.output, pts, cols)
        if not args.json:
            print(f"wrote {args.output} ({len(pts)} points)")
    return 0 if res.accepted else 1


def _eval(args: argparse.Namespace) -> int:
    from gcs.mapping.mission import evaluate_stored, load_mission_map

    try:
        mm = load_mission_map(args.mission, args.data_dir)
        acc = evaluate_stored(mm)
    except (FileNotFoundError, ValueError) as exc:
        print(f"coopsar map eval: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"directory": str(mm.directory), "record": _summary(mm.record), "accuracy": acc}))
        return 0
    print(format_eval(mm.directory, mm.record, acc))
    return 0


def _summary(record: dict) -> dict:
    return {k: record.get(k) for k in ("mission_id", "scenario", "reference", "points", "frames")}


def format_eval(directory: Path, record: dict, acc: dict) -> str:
    """The ``coopsar map eval`` table."""
    lines = [f"map {directory} (mission {record.get('mission_id')}, scenario {record.get('scenario')})"]
    lines.append(f"reference frame: {record.get('reference')}; points: {record.get('points')}")
    lines.append("")
    lines.append(f"{'uav':<10}{'registered':<12}{'rot err deg':>12}{'trans err cm':>14}  reason")
    errs = acc.get("merge_error", {})
    for u, f in record.get("frames", {}).items():
        e = errs.get(u, {})
        lines.append(
            f"{u:<10}{'yes' if f.get('registered') else 'NO':<12}{e.get('rotation_deg', float('nan')):>12.3f}"
            f"{100 * e.get('translation_m', float('nan')):>14.2f}  {f.get('reason', '')}"
        )
    for pair in record.get("pairs", []):
        lines.append(
            f"pair {pair['target']}<-{pair['source']}: fitness {pair['fitness']:.3f}, inlier RMSE "
            f"{100 * pair['inlier_rmse']:.2f} cm, {'accepted' if pair['accepted'] else 'refused: ' + pair['reason']}"
        )
    lines.append("")
    rows = [("merged", acc["map"]), *list(acc.get("per_uav", {}).items())]
    lines.append(
        f"{'cloud':<10}{'points':>9}{'mean cm':>9}{'median':>8}{'rms':>7}{'p95':>7}{'<=5cm':>7}"
        f"{'complete':>10}{'vertical':>10}{'upward':>8}"
    )
    for name, m in rows:
        lines.append(
            f"{name:<10}{m['points']:>9}{100 * m['mean']:>9.2f}{100 * m['median']:>8.2f}{100 * m['rms']:>7.2f}"
            f"{100 * m['p95']:>7.2f}{100 * m['within_tolerance']:>6.1f}%{100 * m['completeness']:>9.1f}%"
            f"{100 * m['completeness_vertical']:>9.1f}%{100 * m['completeness_upward']:>7.1f}%"
        )
    lines.append(
        "accuracy: distance of map points to the nearest true surface; completeness: share of the visible true "
        f"surface (sampled every {100 * acc['map']['spacing']:.1f} cm) with a map point within "
        f"{100 * acc['map']['tolerance']:.0f} cm"
    )
    return "\n".join(lines)


def _simulate(args: argparse.Namespace) -> int:
    from coopsar.scenario import ScenarioError, load_scenario, shipped_scenario
    from gcs.mapping.ingest import MapBuilder
    from gcs.mapping.mission import build_mission_map, evaluate_stored
    from gcs.mapping.simulate import fly

    try:
        name = args.scenario
        scenario = load_scenario(name if name.endswith(".json") else shipped_scenario(name))
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 1
    builder = MapBuilder(voxel_size=args.voxel)
    n = 0
    for scan in fly(scenario, args.seed):
        builder.add_scan(scan.uav_id, scan.seq, scan.pose, scan.points)
        n += 1
    print(f"flew {n} scans: " + ", ".join(f"{u} {builder.point_count(u)} points" for u in builder.uav_ids()))
    try:
        mm = build_mission_map(builder, scenario, args.mission, args.data_dir)
    except ValueError as exc:
        print(f"coopsar map simulate: {exc}", file=sys.stderr)
        return 1
    print(format_eval(mm.directory, mm.record, evaluate_stored(mm)))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from gcs.mapping.bench import format_table, run_bench

    if args.seeds < 1 or args.points < 1000:
        print("coopsar bench map: --seeds must be >= 1 and --points >= 1000", file=sys.stderr)
        return 2
    report = run_bench(args.seeds, args.points, args.hall_seeds, progress=not args.json)
    if args.json:
        print(json.dumps(report))
    else:
        print(format_table(report))
    return 0 if report["summary"]["pass"] else 1


def _priors(args: argparse.Namespace) -> int:
    from coopsar.scenario import ScenarioError, load_scenario, shipped_scenario
    from gcs.mapping.bench_priors import format_priors, run_priors

    try:
        scenarios = [
            load_scenario(n if n.endswith(".json") else shipped_scenario(n)) for n in args.scenario or ["sapience"]
        ]
        report = run_priors(scenarios, args.seed, args.points)
    except (ScenarioError, ValueError) as exc:
        print(f"coopsar bench priors: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else format_priors(report))
    return 0 if report["summary"]["pass"] else 1
