"""``coopsar log export MISSION --mcap``: write a stored mission's recording (imports inside the handler).

The database and data directory are named as ``coopsar serve`` names them: ``--db`` and
``--data-dir``, else ``COOPSAR_DB`` / ``COOPSAR_DATA_DIR``, else the server's defaults
(``runs/gcs/gcs.db``, ``runs/gcs/data``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from coopsar.cli.main import CommandLine

DEFAULT_DB = Path("runs/gcs/gcs.db")
DEFAULT_DATA_DIR = Path("runs/gcs/data")


def _export(args: argparse.Namespace) -> int:
    if not args.mcap:
        print("error: say which format to write: --mcap (the only one so far)", file=sys.stderr)
        return 2
    db = args.db or Path(os.environ.get("COOPSAR_DB", DEFAULT_DB))
    data_dir = args.data_dir or Path(os.environ.get("COOPSAR_DATA_DIR", DEFAULT_DATA_DIR))
    if not db.is_file():
        print(f"error: no database at {db} (give the one `coopsar serve --db` used)", file=sys.stderr)
        return 2
    from gcs.recording import UnknownMission, export_mission
    from gcs.scanlog import ScanLog
    from gcs.store import SqliteStore

    out = args.output or Path(f"{args.mission}.mcap")
    store = SqliteStore(db)
    scans = ScanLog(db, data_dir)
    try:
        stats = export_mission(store, scans, args.mission, out)
    except UnknownMission as exc:
        print(f"error: {exc.args[0]} (database {db})", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        scans.close()
        store.close()
    scans_n = sum(n for t, n in stats.messages.items() if t.endswith("/scan"))
    events_n = stats.messages.get("/events", 0)
    print(f"wrote {out}: {stats.total} messages ({events_n} events, {scans_n} scans) on {len(stats.messages)} channels")
    if stats.unreadable_scans:
        print(f"warning: {stats.unreadable_scans} stored scans were unreadable and are missing", file=sys.stderr)
    return 0


def register(cli: CommandLine) -> None:
    p = cli.subcommand("log", "export", "write a stored mission's recording (MCAP, opens in Foxglove)", _export)
    p.add_argument("mission", help="mission id (m0001...)")
    p.add_argument("--mcap", action="store_true", help="write MCAP with Foxglove's JSON schemas")
    p.add_argument("--db", type=Path, default=None, help=f"SQLite database (default $COOPSAR_DB or {DEFAULT_DB})")
    p.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        help=f"where scans are stored (default $COOPSAR_DATA_DIR or {DEFAULT_DATA_DIR})",
    )
    p.add_argument("-o", "--output", type=Path, default=None, help="output file (default MISSION.mcap)")
