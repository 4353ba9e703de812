"""Building families: every family and seed validates, is connected and has the gaps it claims."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsar.families import (
    AISLE_RANGE,
    BRANCH_RANGE,
    DOOR_RANGE,
    FAMILIES,
    PILLAR_GAP_RANGE,
    generate_building,
    seeds_of,
    split_of,
    variant_of,
)
from coopsar.geometry import Boxes, clearance, floor_height, segment_box_distance
from coopsar.graph import WaypointGraph
from coopsar.scenario import load_scenario, parse_scenario
from coopsar.validation import semantic_problems

RANGES = {"door": DOOR_RANGE, "aisle": AISLE_RANGE, "pillars": PILLAR_GAP_RANGE, "branch": BRANCH_RANGE}
families = st.sampled_from(sorted(FAMILIES))
seeds = st.integers(min_value=0, max_value=10_000)


@settings(max_examples=60, deadline=None)
@given(families, seeds)
def test_every_building_validates_and_is_connected(family: str, seed: int) -> None:
    b = generate_building(family, seed)
    again = parse_scenario(json.loads(b.scenario.model_dump_json(exclude_none=True)))
    assert semantic_problems(again) == []
    graph = WaypointGraph(again)
    assert len(graph.components()) == 1
    assert again.task_ids(), "a building without tasks gives a mapping mission nothing to do"
    assert b.variant == variant_of(family, seed) and b.split == split_of(family, seed)


@settings(max_examples=60, deadline=None)
@given(families, seeds)
def test_gaps_have_the_claimed_widths_and_an_edge_through_them(family: str, seed: int) -> None:
    b = generate_building(family, seed)
    boxes = Boxes.from_scenario(b.scenario)
    graph = WaypointGraph(b.scenario)
    p0 = np.array([graph.position(e.a) for e in graph.edges])
    p1 = np.array([graph.position(e.b) for e in graph.edges])
    for gap in b.gaps:
        lo, hi = RANGES[gap.kind]
        assert lo <= gap.width <= hi, gap
        # mid-gap, the nearest boxes are the gap's sides, each half the width away
        assert clearance(np.array([gap.centre]), boxes)[0] == pytest.approx(gap.width / 2, abs=1e-6), gap
        # some edge of the graph runs through the gap (within a tenth of its width of its centre)
        c = np.array(gap.centre)
        d = _point_segment_distance(c, p0, p1)
        assert d.min() < 0.1 * gap.width, gap
        # and that edge keeps more than the UAV radius from every box
        k = int(np.argmin(d))
        assert segment_box_distance(p0[k : k + 1], p1[k : k + 1], boxes).min() > b.scenario.uavs[0].radius


def _point_segment_distance(c: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    d = p1 - p0
    t = np.clip(np.einsum("ij,ij->i", c - p0, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p0 + t[:, None] * d - c, axis=1)


def test_families_claim_narrow_gaps_over_their_whole_range() -> None:
    """Over a few dozen seeds the doors, aisles, pillar gaps and branches span most of their range."""
    widths: dict[str, list[float]] = {k: [] for k in RANGES}
    for family in ("rooms", "aisles", "pillars", "deadends"):
        for seed in range(25):
            for g in generate_building(family, seed).gaps:
                widths[g.kind].append(g.width)
    for kind, (lo, hi) in RANGES.items():
        assert min(widths[kind]) < lo + 0.1 and max(widths[kind]) > hi - 0.1, (kind, min(widths[kind]))


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_mezzanine_nodes_above_and_below_the_slab(seed: int) -> None:
    s = generate_building("mezzanine", seed).scenario
    slab = next(b for b in s.arena.boxes if b.kind == "platform" and b.min[2] > 1.5)
    pos = np.array([n.position for n in s.graph.nodes])
    over_xy = np.all((pos[:, :2] >= slab.min[:2]) & (pos[:, :2] <= slab.max[:2]), axis=1)
    assert np.any(over_xy & (pos[:, 2] < slab.min[2])), "no node under the slab"
    assert np.any(over_xy & (pos[:, 2] > slab.max[2])), "no node on top of the slab"
    under = pos[over_xy & (pos[:, 2] < slab.min[2])]
    assert np.all(floor_height(under, Boxes.from_scenario(s)) == 0.0)


@given(families, seeds)
def test_split_reserves_one_variant_for_validation(family: str, seed: int) -> None:
    variants = FAMILIES[family][1]
    if split_of(family, seed) == "validation":
        assert variant_of(family, seed) == variants[-1]
    else:
        assert variant_of(family, seed) in variants[:-1]


def test_split_holds_out_about_a_fifth_of_the_seeds() -> None:
    for family in FAMILIES:
        share = sum(split_of(family, s) == "validation" for s in range(2000)) / 2000
        assert 0.15 < share < 0.25, (family, share)
        val = seeds_of(family, "validation", 3)
        assert all(split_of(family, s) == "validation" for s in val) and val == sorted(val)


def test_same_seed_same_building() -> None:
    a = generate_building("aisles", 12).scenario.model_dump()
    assert a == generate_building("aisles", 12).scenario.model_dump()
    assert a != generate_building("aisles", 13).scenario.model_dump()


def test_unknown_family_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown building family 'hangar'.*rooms"):
        generate_building("hangar", 0)


def test_cli_generate_family(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    cmd = [sys.executable, "-m", "coopsar", "scenario", "generate", "--family", "pillars", "--seed", "4"]
    r = subprocess.run([*cmd, "--uavs", "3", "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = load_scenario(out)
    assert len(s.uavs) == 3 and s.name.startswith("pillars-")
    bad = subprocess.run([*cmd[:-4], "--family", "hangar", "--seed", "1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown building family 'hangar'" in bad.stderr
