"""``coopsar bench map`` end to end on a reduced run (slow: it flies simulated missions)."""

from __future__ import annotations

import pytest

from gcs.mapping.bench import format_table, run_bench


@pytest.mark.slow
def test_reduced_bench_runs_and_never_accepts_the_hall_wrong() -> None:
    report = run_bench(seeds=1, points=30_000, hall_seeds=1, progress=False)
    s = report["summary"]
    assert s["hall_accepted_wrong"] == 0
    assert s["accepted"] == 1 and s["rot_err_deg_max"] < 0.5
    table = format_table(report)
    assert "overall:" in table and "hall-copy" in table
