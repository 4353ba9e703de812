"""``coopsar bench all`` wiring and ``bench compare`` logic (coopsar/benchrecord.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from coopsar import benchrecord
from coopsar.benchrecord import Bench, Change, compare, format_compare, load_summary, run_all, server_figures


def _summary(figures: dict[str, dict[str, tuple[float, str]]], ok: bool = True) -> dict:
    return {
        "benchmark": "all",
        "schema": 1,
        "quick": True,
        "started": "2026-12-17T00:00:00+00:00",
        "commit": "abc",
        "machine": {"cpu_count": 2, "load_start": [1.0, 1.0, 1.0], "load_end": [1.0, 1.0, 1.0]},
        "benches": {
            b: {
                "ok": ok,
                "wall_s": 1.0,
                "error": None,
                "figures": {k: {"value": v, "better": d} for k, (v, d) in f.items()},
            }
            for b, f in figures.items()
        },
    }


def test_worse_ratio_by_direction() -> None:
    assert Change("s", "p99", 10.0, 13.0, "lower").worse_ratio == pytest.approx(1.3)
    assert Change("s", "p99", 10.0, 7.0, "lower").worse_ratio == pytest.approx(0.7)
    assert Change("s", "steps_s", 100.0, 50.0, "higher").worse_ratio == pytest.approx(2.0)
    assert Change("s", "steps_s", 100.0, 200.0, "higher").worse_ratio == pytest.approx(0.5)
    assert Change("s", "wrong", 0.0, 1.0, "lower").worse_ratio == float("inf")
    assert Change("s", "wrong", 0.0, 0.0, "lower").worse_ratio == 1.0


def test_compare_flags_only_figures_more_than_25_percent_worse() -> None:
    a = _summary(
        {
            "server": {"p99_ms_at_20": (20.0, "lower"), "held_ratio_at_20": (1.0, "higher")},
            "map": {"wall_s_max": (2.0, "lower")},
        }
    )
    b = _summary(
        {
            "server": {"p99_ms_at_20": (24.9, "lower"), "held_ratio_at_20": (0.7, "higher")},
            "map": {"wall_s_max": (2.6, "lower")},
        }
    )
    text, flagged = format_compare(a, b)
    assert flagged == 2
    worse = [line for line in text.splitlines() if "WORSE" in line]
    assert any("held_ratio_at_20" in line for line in worse)
    assert any("wall_s_max" in line for line in worse)
    assert not any("p99_ms_at_20" in line for line in worse)  # 1.245x: within the margin


def test_compare_notes_missing_and_failed_benches() -> None:
    a = _summary({"server": {"p99_ms_at_20": (20.0, "lower")}, "sim": {"x_s": (1.0, "lower")}})
    b = _summary({"server": {"p99_ms_at_20": (20.0, "lower")}, "policy": {"y_ms": (1.0, "lower")}})
    b["benches"]["server"]["ok"] = False
    changes, notes = compare(a, b)
    assert [c.figure for c in changes] == ["p99_ms_at_20"]
    assert any("sim: only in the first" in n for n in notes)
    assert any("policy: only in the second" in n for n in notes)
    assert any("server: failed" in n for n in notes)


def test_load_summary_names_what_is_wrong(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read a JSON summary"):
        load_summary(bad)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"benchmark": "server", "runs": []}))
    with pytest.raises(ValueError, match="not a `coopsar bench all --json` summary"):
        load_summary(other)


def test_compare_command_exits_1_on_a_regression(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_summary({"map": {"wall_s_max": (2.0, "lower")}})))
    b.write_text(json.dumps(_summary({"map": {"wall_s_max": (3.0, "lower")}})))
    run = [sys.executable, "-m", "coopsar", "bench", "compare"]
    worse = subprocess.run([*run, str(a), str(b)], capture_output=True, text=True, check=False)
    assert worse.returncode == 1, worse.stderr
    assert "WORSE" in worse.stdout and "1 figure(s) more than 25% worse" in worse.stdout
    same = subprocess.run([*run, str(a), str(a)], capture_output=True, text=True, check=False)
    assert same.returncode == 0 and "0 figure(s)" in same.stdout


def test_server_figures_from_a_bench_server_json() -> None:
    data = {
        "runs": [
            {
                "uavs": 20,
                "p50_ms": 3.0,
                "p99_ms": 18.0,
                "held_ratio": 1.0,
                "server_handling_ms": {"task_request": {"mean": 2.0}},
            },
            {"uavs": 20, "dashboards": 3, "p50_ms": 4.0, "p99_ms": float("nan"), "held_ratio": 1.0},
        ]
    }
    f = server_figures(data)
    assert f["p99_ms_at_20"] == {"value": 18.0, "better": "lower"}
    assert f["srv_request_mean_ms_at_20"]["value"] == 2.0
    assert f["d3_p50_ms_at_20"]["value"] == 4.0
    assert "d3_p99_ms_at_20" not in f  # NaN is no figure


def test_bench_all_runs_a_real_benchmark_and_writes_the_schema() -> None:
    # A real (small) benchmark through the same subprocess path as `bench all`, plus one
    # that fails: the failure is recorded and does not lose the other's figures.
    tiny = (
        Bench("policy", ("bench", "policy"), ("bench", "policy", "--repeats", "3")),
        Bench("broken", ("bench", "policy"), ("bench", "policy", "--no-such-option")),
    )
    s = run_all(True, benches=tiny)
    assert s["benchmark"] == "all" and s["schema"] == benchrecord.SCHEMA_VERSION and s["quick"] is True
    assert s["machine"]["cpu_count"] >= 1 and len(s["machine"]["load_start"]) == 3
    pol = s["benches"]["policy"]
    assert pol["ok"], pol["error"]
    assert pol["figures"] and all(v["better"] in {"lower", "higher"} for v in pol["figures"].values())
    broken = s["benches"]["broken"]
    assert not broken["ok"] and "exit 2" in broken["error"]
    json.dumps(s)  # serialisable as written by --json
    with pytest.raises(ValueError, match="unknown benchmark"):
        run_all(True, only=["nope"], benches=tiny)


def test_json_output_is_found_after_log_lines() -> None:
    from coopsar.benchrecord import parse_json_output

    assert parse_json_output('{"a": 1}') == {"a": 1}
    assert parse_json_output('loading...\nwarming up\n{"summary": {"wall_s_max": 1.5}}\n') == {
        "summary": {"wall_s_max": 1.5}
    }
    with pytest.raises(ValueError, match="no JSON"):
        parse_json_output("Traceback (most recent call last):\n  boom")


def test_map_figures_keep_time_accuracy_and_wrong_merges() -> None:
    from coopsar.benchrecord import map_figures

    f = map_figures(
        {"summary": {"wall_s_max": 2.4, "rot_err_deg_max": 0.09, "trans_err_m_max": 0.023, "accepted": 3,
                     "hall_accepted_wrong": 0, "seeds": 3, "pass": False}}
    )  # fmt: skip
    assert f["wall_s_max"]["better"] == "lower" and f["rot_err_deg_max"]["better"] == "lower"
    assert f["trans_err_m_max"]["better"] == "lower" and f["hall_accepted_wrong"]["better"] == "lower"
    assert f["accepted"]["better"] == "higher"
    assert "seeds" not in f and "pass" not in f


def test_generic_figures_know_which_way_is_better() -> None:
    from coopsar.benchrecord import generic_figures

    f = generic_figures(
        {"target_ms": 5.0, "rows": [{"median_ms": 0.4, "name": "x"}], "a": {"env_steps_per_s": 900.0},
         "levels": {"true_steps": 3, "latency_mean_frames": 1.2}, "count": 7, "us_per_sample_wall": 90.0}
    )  # fmt: skip
    assert f["rows.0.median_ms"]["better"] == "lower"
    assert f["a.env_steps_per_s"]["better"] == "higher"
    assert f["levels.latency_mean_frames"]["better"] == "lower"
    assert f["us_per_sample_wall"]["better"] == "lower"  # "per_sample" is not a rate
    assert "target_ms" not in f and "levels.true_steps" not in f and "count" not in f
