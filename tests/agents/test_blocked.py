"""Onboard blocked-edge detection: no progress on one edge for ``after_s`` of flying is reported once."""

from __future__ import annotations

import numpy as np
import pytest

from agents.blocked import BlockedConfig, EdgeWatch

TARGET = np.array([5.0, 0.0, 1.0])


def _feed(w: EdgeWatch, key, xs, t0: float = 0.0, dt: float = 0.1):
    hits = []
    for k, x in enumerate(xs):
        hit = w.update(key, "A", "B", np.array([x, 0.0, 1.0]), TARGET, t0 + k * dt)
        if hit is not None:
            hits.append((round(t0 + k * dt, 3), hit))
    return hits


def test_stuck_on_an_edge_is_reported_once_after_the_limit() -> None:
    w = EdgeWatch(BlockedConfig(after_s=3.0))
    key = ("m1", 4, 1)
    hits = _feed(w, key, [1.0] * 100)  # 10 s pressed against an obstacle 4 m short of B
    assert len(hits) == 1
    t, hit = hits[0]
    assert t == pytest.approx(3.0, abs=0.11)
    assert (hit.from_node, hit.to_node, hit.key) == ("A", "B", key)
    assert hit.stalled_s >= 3.0 and hit.distance_m == pytest.approx(4.0)


def test_progress_keeps_it_quiet_and_slow_creeping_does_not() -> None:
    w = EdgeWatch(BlockedConfig(after_s=3.0, progress_m=0.3))
    assert _feed(w, ("m1", 1, 1), np.linspace(0.0, 4.5, 100)) == []  # 0.45 m/s: progress all along
    creep = np.linspace(0.0, 0.2, 100)  # 2 cm/s along the edge: under progress_m in 10 s
    assert len(_feed(w, ("m1", 2, 1), creep, t0=20.0)) == 1


def test_time_not_flying_the_edge_does_not_count() -> None:
    w = EdgeWatch(BlockedConfig(after_s=3.0, max_gap_s=0.5))
    key = ("m1", 1, 2)
    assert _feed(w, key, [1.0] * 20) == []  # 2 s flying, no progress
    assert _feed(w, key, [1.0] * 9, t0=60.0) == []  # a minute's hold later: 0.9 s more, not 60
    assert len(_feed(w, key, [1.0] * 5, t0=61.0)) == 1  # 2 + 0.9 + 0.4 > 3 s of flying


def test_a_new_mission_forgets_the_edges_reported() -> None:
    w = EdgeWatch(BlockedConfig(after_s=1.0))
    key = ("m1", 1, 1)
    assert len(_feed(w, key, [1.0] * 30)) == 1
    assert _feed(w, key, [1.0] * 30, t0=10.0) == []  # once per edge
    w.reset()
    assert len(_feed(w, key, [1.0] * 30, t0=20.0)) == 1


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="after_s"):
        BlockedConfig(after_s=0.0)
    with pytest.raises(ValueError, match="progress_m"):
        BlockedConfig(progress_m=-1.0)
