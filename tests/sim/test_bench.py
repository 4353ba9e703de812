"""``coopsar bench sim`` runs all three cases and reports consistent figures (no timing asserts)."""

from __future__ import annotations

import json

from sim.bench import format_table, run_bench


def test_bench_small_run_reports_every_case() -> None:
    r = run_bench(num_envs=2, steps=3, async_envs=2, async_steps=2)
    json.dumps(r)
    for key in ("a", "b", "c"):
        assert r[key]["env_steps_per_s"] > 0
        assert r[key]["steps"] > 0
    assert r["a"]["depth_hw"] == [24, 32] and r["b"]["depth_hw"] == [48, 64]
    assert r["ratio_a_over_c"] == round(r["a"]["env_steps_per_s"] / r["c"]["env_steps_per_s"], 2)
    table = format_table(r)
    assert "(a) BatchedGuidanceEnv" in table and "ratio (a)/(c)" in table
