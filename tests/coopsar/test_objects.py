"""Targets and clutter in the scenario schema: shapes, defaults, and clear refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsar.objects import DEFAULT_SIZES, object_envelope, object_parts
from coopsar.scenario import ScenarioError, Target, parse_scenario
from tests.sim.sensors.test_targets import hall


def _refused(data: dict) -> list[tuple[str, str]]:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data)
    return exc.value.problems


def test_defaults_and_quarter_turns() -> None:
    t = Target(id="m", kind="mannequin", position=(1.0, 2.0, 0.0))
    lo, hi = object_envelope(t)
    assert np.allclose(hi - lo, DEFAULT_SIZES["mannequin/lying"])
    turned = Target(id="m", kind="mannequin", position=(1.0, 2.0, 0.0), yaw=math.pi / 2)
    lo, hi = object_envelope(turned)
    length, width, height = DEFAULT_SIZES["mannequin/lying"]
    assert np.allclose(hi - lo, (width, length, height))
    assert np.allclose((lo + hi)[:2] / 2, (1.0, 2.0)) and lo[2] == 0.0
    standing = Target(id="s", kind="mannequin", pose="standing", position=(0, 0, 1.0), size=(0.5, 0.3, 1.6))
    p_lo, p_hi = object_parts(standing)
    assert p_lo.shape == (3, 3) and p_hi[:, 2].max() == pytest.approx(2.6)


@pytest.mark.parametrize(
    ("change", "path", "words"),
    [
        (lambda d: d["targets"][0].update(yaw=0.3), "$.targets[0].yaw", "multiple of pi/2"),
        (lambda d: d["targets"][2].update(pose="lying"), "$.targets[2]", "mannequins only"),
        (lambda d: d["targets"][0].update(size=[0.5, 0, 1]), "$.targets[0].size", "positive"),
        (lambda d: d["targets"][0].update(position=[7.9, 3.0, 0.0]), "$.targets[0].position", "intersects box 'e'"),
        (lambda d: d["targets"][1].update(position=[4.0, 4.3, 0.4]), "$.targets[1].position", "does not rest"),
        (lambda d: d["targets"][0].update(position=[4.0, 1.3, 0.0]), "$.targets[0].position", "flight corridor"),
        (lambda d: d["clutter"][0].update(position=[4.0, 3.0, 0.0]), "$.clutter[0].position", "intersects mannequin"),
        (lambda d: d["clutter"][0].update(position=[9.0, 3.0, 0.0]), "$.clutter[0].position", "outside the arena"),
        (lambda d: d["clutter"][0].update(kind="sofa"), "$.clutter[0].kind", "debris"),
    ],
)
def test_bad_objects_are_refused_by_path(change, path: str, words: str) -> None:
    data = hall()
    change(data)
    problems = _refused(data)
    assert any(p == path and words in m for p, m in problems), problems


def test_a_box_may_rest_on_an_obstacle() -> None:
    data = hall()
    data["arena"]["boxes"].append({"id": "crate", "kind": "obstacle", "min": [2.0, 2.0, 0.0], "max": [2.6, 2.6, 0.8]})
    data["targets"][2]["position"] = [2.3, 2.3, 0.8]
    assert parse_scenario(data).targets[2].position[2] == 0.8


@pytest.mark.parametrize("family", [None, "rooms", "mezzanine"])
def test_generated_objects_leave_the_graph_flyable(family: str | None, tmp_path) -> None:
    from coopsar.cli.main import main
    from coopsar.generate import generate_scenario
    from coopsar.graph import WaypointGraph
    from coopsar.scenario import load_scenario
    from coopsar.validation import ObjectCheck

    out = tmp_path / "s.json"
    args = ["scenario", "generate", "--seed", "7", "--targets", "5", "--clutter", "3", "-o", str(out)]
    assert main(args + (["--family", family] if family else [])) == 0
    s = load_scenario(out)
    assert len(s.targets) == 5 and len(s.clutter) == 3
    if family is None:
        base = generate_scenario(7)
    else:
        from coopsar.families import generate_building

        base = generate_building(family, 7).scenario
    assert WaypointGraph(s).edges == WaypointGraph(base).edges  # the corridors are unchanged
    check = ObjectCheck.of(s)
    for obj in [*s.targets, *s.clutter]:  # each clear of every edge and node, by the graph clearance
        assert check.problem(obj) is None
        check.add(obj)


def test_placement_refuses_what_does_not_fit() -> None:
    from coopsar.placement import place_objects

    s = parse_scenario(hall())
    with pytest.raises(ScenarioError, match=r"\$\.targets.*no free place"):
        place_objects(s, 1, 400, 0, tries=50)
    with pytest.raises(ValueError, match="--targets"):
        place_objects(s, 1, -1, 0)


def test_an_object_on_a_take_off_pad_is_refused() -> None:
    """A box on uav1's home, under its home node: clear of the node (0.7 m below it, clearance
    0.4 m) and of every edge, but in the column the UAV takes off and lands through."""
    data = hall(objects=False)
    data["targets"] = [{"id": "b", "kind": "box", "position": [1.0, 1.0, 0.0]}]
    with pytest.raises(ScenarioError, match=r"\$\.targets\[0\]\.position.*take-off column of 'uav1'"):
        parse_scenario(data)
    data["targets"] = [{"id": "b", "kind": "box", "position": [1.0, 1.8, 0.0]}]  # 0.65 m aside: fine
    assert parse_scenario(data).targets[0].position[1] == 1.8
