"""``coopsar log export MISSION --mcap`` through the real command line, on a real database."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from coopsar.cli.main import main
from tests.gcs.recording.conftest import Recorded


def test_missing_database_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "nope.db"
    assert main(["log", "export", "m1", "--mcap", "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert f"no database at {db}" in err
    assert not db.exists(), "a missing database must not be created"


def test_unknown_mission_and_missing_format(recorded: Recorded, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--db", str(recorded.db), "--data-dir", str(recorded.data_dir)]
    assert main(["log", "export", "m7", "--mcap", *args]) == 2
    err = capsys.readouterr().err
    assert "no mission 'm7'" in err and "it has: m1" in err and str(recorded.db) in err
    assert main(["log", "export", "m1", *args]) == 2
    assert "--mcap" in capsys.readouterr().err


def test_export_writes_a_readable_file(recorded: Recorded, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out" / "rec.mcap"
    where = ["--db", str(recorded.db), "--data-dir", str(recorded.data_dir)]
    rc = main(["log", "export", "m1", "--mcap", *where, "-o", str(out)])
    assert rc == 0
    scans = recorded.scans.count("m1")
    assert f"wrote {out}" in capsys.readouterr().out
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
    assert sum(v for t, v in counts.items() if t.endswith("/scan")) == scans > 0
