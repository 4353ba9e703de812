"""``coopsar bench priors``: right priors accepted, wrong ones never accepted, on a generated building."""

from __future__ import annotations

import json

from coopsar.cli.main import main
from gcs.mapping.bench_priors import format_priors, run_priors
from tests.gcs.mapping.conftest import generated_building
from tests.sim.sensors.test_targets import hall


def test_pillar_field_right_priors_accepted_and_copies_refused() -> None:
    report = run_priors([generated_building("pillars", 307)], points=30_000)
    s = report["summary"]
    assert (s["right_priors"], s["wrong_priors"]) == (4, 5)
    assert s["right_accepted"] == 4 and s["accepted_wrong"] == 0 and s["pass"]
    copies = [r for r in report["rows"] if r["case"].startswith("copy")]
    assert all(r["verdict"] == "refused" and "free space" in r["reason"] for r in copies)
    assert "overall: PASS" in format_priors(report)


def test_a_one_uav_building_is_refused_with_the_reason(tmp_path, capsys) -> None:
    path = tmp_path / "one.json"
    path.write_text(json.dumps(hall(objects=False)))
    assert main(["bench", "priors", "--scenario", str(path)]) == 2
    assert "registers uav2 onto uav1" in capsys.readouterr().err
