"""``coopsar serve`` and ``coopsar bench server`` (heavy imports inside the handlers)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from coopsar.cli.main import CommandLine


def _serve(args: argparse.Namespace) -> int:
    from web.server import serve
    from web.settings import Settings

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides = {
        "scenario": args.scenario,
        "host": args.host,
        "port": args.port,
        "db": args.db,
        "data_dir": args.data_dir,
        "time_scale": args.time_scale,
        "mavlink_port": args.mavlink_port,
        "default_allocator": args.allocator,
        "mavlink_key_file": args.mavlink_key_file,
        "tls_cert": args.tls_cert,
        "tls_key": args.tls_key,
    }
    if args.no_mavlink:
        overrides["mavlink_enabled"] = False
    if args.mavlink_unsigned:
        overrides["mavlink_unsigned"] = True
    try:
        settings = Settings.load(args.config, **overrides)
    except ValueError as exc:
        print(f"error: {exc}")
        return 2
    settings, made = settings.with_generated_tokens()
    for role, token in made.items():
        print(f"generated {role} token (set COOPSAR_{role.upper()}_TOKENS to choose your own): {token}", flush=True)
    if not settings.uav_tokens:
        print("warning: no UAV link tokens configured (COOPSAR_UAV_TOKENS); every drone link will be refused")
    return serve(settings)


def _bench(args: argparse.Namespace) -> int:
    from web.bench import main

    return main(args)


def register(cli: CommandLine) -> None:
    p = cli.command("serve", "run the ground-station server (REST, drone link, live events)", _serve)
    p.add_argument("--scenario", type=Path, default=None, help="scenario file (default: sapience)")
    p.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default 8000; 0: any free port)")
    p.add_argument("--db", type=Path, default=None, help="SQLite database (default runs/gcs/gcs.db)")
    p.add_argument("--data-dir", type=Path, default=None, help="where maps are written")
    p.add_argument("--config", type=Path, default=None, help="settings file (JSON or TOML)")
    p.add_argument("--allocator", default=None, help="default allocator (default auto; auto@SECONDS: deadline)")
    p.add_argument("--time-scale", type=float, default=None, help="mission clock rate (simulation only)")
    p.add_argument("--mavlink-port", type=int, default=None, help="MAVLink UDP port (default 14550)")
    p.add_argument("--no-mavlink", action="store_true", help="do not listen for MAVLink")
    p.add_argument(
        "--mavlink-key-file",
        type=Path,
        default=None,
        help="MAVLink signing key file (default <data-dir>/mavlink.key, created if missing; "
        "or set COOPSAR_MAVLINK_SIGNING_KEY)",
    )
    p.add_argument(
        "--mavlink-unsigned", action="store_true", help="turn MAVLink signing off (insecure; for unsigned vehicles)"
    )
    p.add_argument("--tls-cert", type=Path, default=None, help="TLS certificate (PEM): serve HTTPS and WSS")
    p.add_argument("--tls-key", type=Path, default=None, help="TLS private key (PEM) of --tls-cert")

    b = cli.subcommand("bench", "server", "drone-link load test: 20 then 50 UAVs at 20 Hz plus task requests", _bench)
    b.add_argument("--uavs", default="20,50", help="comma-separated fleet sizes (default 20,50)")
    b.add_argument("--duration", type=float, default=10.0, help="seconds per fleet size (default 10)")
    b.add_argument("--rate", type=float, default=20.0, help="telemetry Hz per UAV (default 20)")
    b.add_argument("--request-period", type=float, default=1.0, help="seconds between task requests per UAV")
    b.add_argument(
        "--plan-every",
        type=float,
        default=0.0,
        help="also ask the server's planner for a plan every S seconds (0: off); each size runs without and with it",
    )
    b.add_argument("--plan-size", default="5x50", help="UAVSxTASKS of the random planning problem (default 5x50)")
    b.add_argument("--plan-deadline", type=float, default=1.0, help="planning deadline, seconds (default 1)")
    b.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    b.add_argument(
        "--dashboards",
        type=int,
        default=0,
        metavar="K",
        help="also keep K operator dashboards open (K /ws/events websockets and a scene) during the load",
    )
