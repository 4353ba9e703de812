"""Fixtures: two overlapping clouds of a known building in known frames, without ray casting.

The clouds are grid samples of the true surfaces (:func:`gcs.mapping.accuracy.surface_samples`)
cut into two overlapping regions, thinned, given 1 cm of noise and expressed in two
different frames. That makes registration tests exact about the truth and fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from coopsar.scenario import Scenario
from gcs.mapping.accuracy import surface_samples
from gcs.mapping.simulate import symmetric_hall
from gcs.mapping.transforms import apply, pose_to_matrix


@dataclass
class CloudPair:
    """Target cloud (frame A = world), source cloud in frame B, and the true A <- B transform."""

    scenario: Scenario
    target: np.ndarray
    source: np.ndarray
    truth: np.ndarray


def make_pair(
    scenario: Scenario,
    split: tuple[float, float],
    frame_b: tuple[float, float, float, float],
    n: int = 20_000,
    noise: float = 0.01,
    seed: int = 0,
    axis: int = 0,
) -> CloudPair:
    rng = np.random.default_rng(seed)
    pts = surface_samples(scenario, 0.05).points
    a = pts[pts[:, axis] < split[1]]
    b = pts[pts[:, axis] > split[0]]
    a = a[rng.choice(len(a), min(n, len(a)), replace=False)] + rng.normal(0, noise, (min(n, len(a)), 3))
    b = b[rng.choice(len(b), min(n, len(b)), replace=False)] + rng.normal(0, noise, (min(n, len(b)), 3))
    t_wb = pose_to_matrix(frame_b)
    return CloudPair(scenario, a, apply(np.linalg.inv(t_wb), b), t_wb)


def generated_building(kind: str, seed: int, targets: int = 6, clutter: int = 4) -> Scenario:
    """``coopsar scenario generate --family KIND --seed SEED --targets 6 --clutter 4`` (``hall``: no family)."""
    from coopsar.families import generate_building
    from coopsar.generate import generate_scenario
    from coopsar.placement import place_objects

    base = generate_scenario(seed) if kind == "hall" else generate_building(kind, seed).scenario
    return place_objects(base, seed, targets, clutter)


@pytest.fixture(scope="session")
def sapience_pair(sapience: Scenario) -> CloudPair:
    return make_pair(sapience, (3.0, 7.5), (10.5, 3.2, 1.0, math.pi))


@pytest.fixture(scope="session")
def hall_pair() -> CloudPair:
    return make_pair(symmetric_hall(), (-1.0, 11.0), (8.5, 8.5, 0.0, -3 * math.pi / 4), n=20_000)


@dataclass
class StoredMission:
    """A demo mapping mission flown in simulation, ingested scan by scan, merged and stored."""

    scenario: Scenario
    data_dir: object
    result: object
    builder: object
    scans: list = field(default_factory=list)


@pytest.fixture(scope="session")
def demo_mission(demo_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> StoredMission:
    from gcs.mapping.ingest import MapBuilder
    from gcs.mapping.mission import build_mission_map
    from gcs.mapping.simulate import fly
    from sim.sensors.lidar3d import Lidar3DParams

    builder = MapBuilder(voxel_size=0.05)
    scans = list(fly(demo_scenario, 3, scan_spacing=0.6, lidar_params=Lidar3DParams(h_resolution_deg=0.8)))
    for scan in scans:
        assert builder.add_scan(scan.uav_id, scan.seq, scan.pose, scan.points)
        # The link retransmits unacknowledged scans: a second copy must change nothing.
        assert not builder.add_scan(scan.uav_id, scan.seq, scan.pose, scan.points)
    data_dir = tmp_path_factory.mktemp("gcsdata")
    result = build_mission_map(builder, demo_scenario, "mapping", data_dir)
    return StoredMission(demo_scenario, data_dir, result, builder, scans)
