"""The latency benchmark measures every row and reports the ratios."""

from __future__ import annotations

import pytest

from agents.guidance.training.bench_policy import format_table, run_bench


@pytest.mark.slow
def test_bench_policy_reports_all_rows() -> None:
    res = run_bench(None, repeats=5, update_repeats=1)
    names = [r["name"] for r in res["rows"]]
    assert len(names) == 5
    assert all(r["median_ms"] > 0 for r in res["rows"])
    assert res["rows"][2]["params"] > res["rows"][0]["params"]  # wide has more parameters than narrow
    text = format_table(res)
    assert "5 ms target" in text and "separate/shared" in text
