"""``coopsar sim vehicle`` (one SITL UAV process) and ``coopsar bench sim``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from coopsar.cli.main import CommandLine


def register(cli: CommandLine) -> None:
    p = cli.subcommand("sim", "vehicle", "run one SITL UAV: PX4-like MAVLink 2 over UDP + sensor channel", _vehicle)
    p.add_argument("--scenario", required=True, help="scenario JSON path or shipped name (sapience, demo)")
    p.add_argument("--uav", required=True, help="UAV id in the scenario")
    p.add_argument(
        "--mavlink",
        default="udpin:127.0.0.1:0",
        help="MAVLink address: udpin:HOST:PORT (listen; port 0 = any) or udpout:HOST:PORT (default %(default)s)",
    )
    _signing_args(p)
    p.add_argument("--sensors", default="127.0.0.1:0", help="sensor channel HOST:PORT to serve ('none': off)")
    p.add_argument("--speed", type=float, default=1.0, help="time acceleration (default 1 = real time)")
    p.add_argument("--sysid", type=int, default=None, help="MAVLink system id (default: UAV index + 1)")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--offboard-loss", type=float, default=0.5, help="offboard setpoint timeout, s")
    p.add_argument("--failsafe-land", type=float, default=5.0, help="hold this long after offboard loss, then land, s")
    p.add_argument("--takeoff-alt", type=float, default=1.0, help="default take-off height, m")
    p.add_argument("--sensor-hz", type=float, default=10.0, help="depth/scan/downward/SLAM rate")
    p.add_argument("--cloud-hz", type=float, default=5.0, help="3-D LiDAR sweep rate (0: off)")
    p.add_argument("--depth-shape", default="48x64", help="forward depth HxW (default %(default)s)")
    p.add_argument("--lidar-res", type=float, default=0.4, help="3-D LiDAR horizontal resolution, degrees")
    p.add_argument("--duration", type=float, default=None, help="stop after this much vehicle time, s")
    p.add_argument(
        "--firmware",
        choices=("px4", "ardupilot"),
        default="px4",
        help="autopilot profile: PX4 (OFFBOARD) or ArduCopter-like (GUIDED, ArduPilot modes and params)",
    )

    b = cli.subcommand("bench", "sim", "env-steps/s of the batched guidance env vs gymnasium AsyncVectorEnv", _bench)
    b.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    b.add_argument("--envs", type=int, default=64, help="envs per batch (default %(default)s)")
    b.add_argument("--steps", type=int, default=300, help="timed steps per case (default %(default)s)")
    b.add_argument("--async-envs", type=int, default=None, help="AsyncVectorEnv workers (default: --envs)")
    b.add_argument("--async-steps", type=int, default=60, help="timed steps of the AsyncVectorEnv case")
    b.add_argument("--scenario", default="sapience", help="scenario (default %(default)s)")
    b.add_argument("--threads", type=int, default=0, help="numba threads for the batched env (0: sequential)")


def _signing_args(p: argparse.ArgumentParser) -> None:
    """MAVLink signing options (see :mod:`coopsar.mavsign`): signed with the shared key by default."""
    p.add_argument(
        "--mavlink-key-file",
        default=None,
        help="MAVLink signing key file (default $COOPSAR_MAVLINK_KEY_FILE or runs/gcs/data/mavlink.key, "
        "created if missing; or set COOPSAR_MAVLINK_SIGNING_KEY)",
    )
    p.add_argument(
        "--mavlink-unsigned",
        action="store_true",
        help="no MAVLink signing, for standard clients (MAVSDK, QGC) without a key; insecure on a shared network",
    )
    p.add_argument(
        "--mavlink-allow-unsigned", action="store_true", help="sign, but also accept unsigned frames (never bad ones)"
    )


def _depth_shape(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--depth-shape must be HxW (e.g. 48x64), got {text!r}") from None
    if h < 1 or w < 1:
        raise SystemExit(f"--depth-shape must be positive, got {text!r}")
    return h, w


def _vehicle(args: argparse.Namespace) -> int:
    import signal
    import threading
    from dataclasses import replace

    from coopsar.mavsign import resolve_key
    from coopsar.scenario import ScenarioError
    from sim.sensors.depth import DepthCameraParams
    from sim.sensors.lidar3d import Lidar3DParams
    from sim.sitl.autopilot import AutopilotParams
    from sim.sitl.suite import SuiteParams
    from sim.sitl.vehicle import SitlVehicle, VehicleConfig

    h, w = _depth_shape(args.depth_shape)
    try:
        key = resolve_key(key_file=args.mavlink_key_file, unsigned=args.mavlink_unsigned)
        suite = replace(
            SuiteParams(),
            depth=DepthCameraParams(width=w, height=h),
            lidar=Lidar3DParams(h_resolution_deg=args.lidar_res),
        )
        cfg = VehicleConfig(
            scenario=args.scenario,
            uav=args.uav,
            mavlink=args.mavlink,
            sensors=None if args.sensors.lower() == "none" else args.sensors,
            speed=args.speed,
            sysid=args.sysid,
            seed=args.seed,
            sensor_hz=args.sensor_hz,
            cloud_hz=args.cloud_hz,
            autopilot=AutopilotParams(
                offboard_loss_s=args.offboard_loss, failsafe_land_s=args.failsafe_land, takeoff_alt=args.takeoff_alt
            ),
            suite=suite,
            firmware=args.firmware,
            mavlink_key=key,
            mavlink_allow_unsigned=args.mavlink_allow_unsigned,
        )
        vehicle = SitlVehicle(cfg)
    except (ScenarioError, ValueError, KeyError, OSError) as exc:
        print(f"coopsar sim vehicle: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _stop(_sig: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(json.dumps(vehicle.ready_info()), flush=True)
    try:
        vehicle.run(stop, duration_s=args.duration)
    finally:
        vehicle.close()
    print(json.dumps({"event": "stopped", "uav": vehicle.uav.id, "t": round(vehicle.t, 3)}), flush=True)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sim.bench import format_table, run_bench

    result = run_bench(
        num_envs=args.envs,
        steps=args.steps,
        async_envs=args.async_envs,
        async_steps=args.async_steps,
        scenario=args.scenario,
        threads=args.threads,
        progress=not args.json,
    )
    print(json.dumps(result) if args.json else format_table(result))
    return 0
