"""The altitude filter on the issue's edge cases, fed by the simulator's depth camera and IMU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.altitude import AltitudeFilter, AltitudeFilterParams
from sim.sensors.imu import Imu, ImuParams
from tests.agents.altitude.conftest import DT, fly, hover, path


def _out_and_back(speed: float) -> np.ndarray:
    start = np.array([0.8, 0.0, 2.0])
    return np.concatenate(
        [
            hover(start, 1.0),
            path((0.8, 0.0, 2.0, 1.0), (3.2, 0.0, 2.0, speed)),
            hover([3.2, 0.0, 2.0], 1.0),
            path((3.2, 0.0, 2.0, 1.0), (0.8, 0.0, 2.0, speed)),
            hover(start, 1.0),
        ]
    )


@pytest.mark.parametrize("speed", [0.2, 1.0], ids=["slow", "fast"])
def test_ledge_crossed_slowly_or_quickly(filt: AltitudeFilter, speed: float) -> None:
    f = fly(_out_and_back(speed), filt, seed=3)
    true_steps = f.true_step_frames()
    detected = f.level_frames()
    assert len(true_steps) == 2
    assert len(detected) == 2, f"expected exactly two level changes, got frames {detected} (truth {true_steps})"
    for k_true, k_det in zip(true_steps, detected, strict=True):
        assert abs(k_det - k_true) <= 3
    on = f.est[true_steps[0] + 5]
    assert on.floor_z == pytest.approx(1.0, abs=0.03)
    assert on.height == pytest.approx(1.0, abs=0.03)
    assert f.err.max() < 0.05
    assert np.sqrt(np.mean(f.err**2)) < 0.02


def test_return_to_takeoff_floor_restores_exactly_the_same_offset(filt: AltitudeFilter) -> None:
    flight = np.concatenate([_out_and_back(0.5), _out_and_back(1.0)])
    f = fly(flight, filt, seed=5)
    assert f.est[-1].level_changes == 4
    assert f.est[-1].floor_z == 0.0  # snapped back to the take-off floor, not 0 + accumulated error
    platform_visits = {e.floor_z for e in f.est if e.floor_z > 0.5}
    assert len(platform_visits) == 1  # the second visit snaps to the level found on the first
    assert filt.levels[0] == 0.0 and len(filt.levels) == 2


@pytest.mark.parametrize("rate", [0.5, 1.0])
def test_climb_and_descent_over_flat_floor_are_not_level_changes(filt: AltitudeFilter, rate: float) -> None:
    low, high = [0.8, 0.0, 0.8], [0.8, 0.0, 2.6]
    flight = np.concatenate(
        [hover(low, 1.0)] + [path((*low, 1.0), (*high, rate), (*low, rate)) for _ in range(3)] + [hover(low, 1.0)]
    )
    f = fly(flight, filt, seed=7)
    assert f.level_frames() == []
    assert all(e.floor_z == 0.0 for e in f.est)
    assert f.err.max() < 0.05


def test_all_patches_invalid_coasts_on_the_imu_and_says_so() -> None:
    filt = AltitudeFilter(home_floor_z=0.0)
    climb = path((0.8, 0.0, 1.0, 1.0), (0.8, 0.0, 2.0, 0.5))
    flight = np.concatenate([hover([0.8, 0.0, 1.0], 3.0), climb, hover([0.8, 0.0, 2.0], 2.0)])
    blind = np.zeros(len(flight), dtype=bool)
    start = 90 + 10
    blind[start : start + 30] = True  # one second without depth, mid-climb
    f = fly(flight, filt, seed=9, blind=blind)
    coast = [f.est[k] for k in range(start, start + 30)]
    assert all(e.coasting and e.valid_patches == 0 and math.isnan(e.measured_height) for e in coast)
    assert coast[-1].coast_time == pytest.approx(30 * DT, abs=1e-9)
    assert not f.est[start - 1].coasting and not f.est[start + 30].coasting
    assert f.est[start + 30].coast_time == 0.0
    assert f.err[start : start + 30].max() < 0.04  # IMU dead-reckoning over one second
    assert f.level_frames() == []


def _late_ticks(n: int, seed: int) -> np.ndarray:
    """Frames a starved agent skips: runs of 0.33 to 1.33 s (10 to 40 frames) after about a third of ticks."""
    rng = np.random.default_rng(seed)
    skip = np.zeros(n, dtype=bool)
    k = 30
    while k < n - 1:
        if rng.random() < 0.3:
            run = int(rng.integers(10, 41))
            skip[k : min(k + run, n - 1)] = True
            k += run
        k += 1
    return skip


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_late_ticks_over_climbs_and_the_ledge_keep_the_estimate(seed: int) -> None:
    """A starved agent reads a frame only every 0.3 to 1.3 s: no false level change, z stays on the truth.

    Before the IMU displacement and the bias guard, a 1 s gap during a 0.3 m/s climb read as a
    0.3 m floor step, and the bias swung to its limit after a few gaps.
    """
    low, high = [0.8, 0.0, 0.8], [0.8, 0.0, 2.4]
    flight = np.concatenate(
        [hover(low, 1.0)]
        + [path((*low, 1.0), (*high, 0.3), (*low, 0.5)) for _ in range(2)]
        + [hover([0.8, 0.0, 2.0], 1.0), path((0.8, 0.0, 2.0, 1.0), (3.2, 0.0, 2.0, 0.5)), hover([3.2, 0.0, 2.0], 1.0)]
    )
    skip = _late_ticks(len(flight), seed)
    assert skip.sum() > 0.4 * len(flight)
    filt = AltitudeFilter(home_floor_z=0.0)
    f = fly(flight, filt, seed=seed, skip=skip)
    true_steps = f.true_step_frames()
    assert len(true_steps) == 1 and len(f.level_frames()) == 1, (f.level_frames(), true_steps)
    assert abs(f.level_frames()[0] - true_steps[0]) <= 1
    assert f.est[-1].floor_z == pytest.approx(1.0, abs=0.05)
    assert f.err.max() < 0.08
    assert abs(f.est[-1].vz_bias) < 0.1


def test_a_frame_after_a_long_gap_corrects_z_but_not_the_bias() -> None:
    filt = AltitudeFilter(home_floor_z=0.0)
    flight = hover([0.8, 0.0, 1.5], 3.0)
    skip = np.zeros(len(flight), dtype=bool)
    skip[-31:-1] = True  # one second unseen before the last frame
    imu = Imu(ImuParams(vz_bias_init_std=0.0, vz_bias_walk=0.0), np.random.default_rng(4), 1)
    imu.bias[:] = 0.05
    f = fly(flight, filt, seed=4, imu=imu, skip=skip)
    before, after = f.est[-2], f.est[-1]
    assert after.vz_bias == before.vz_bias  # a 1 s interval teaches nothing about the bias
    assert abs(after.z - 1.5) < 0.05
    with pytest.raises(ValueError, match="imu_dz must be finite"):
        filt.update(np.full((60, 106), 1.5), 0.0, 10.0, imu_dz=float("nan"))
    with pytest.raises(ValueError, match="bias_max_dt"):
        AltitudeFilterParams(bias_max_dt=0.0)


def test_bias_is_estimated_and_a_first_order_filter_leaks_it_into_the_floor_offset() -> None:
    flight = np.concatenate(
        [hover([0.8, 0.0, 2.0], 20.0), path((0.8, 0.0, 2.0, 1.0), (3.2, 0.0, 2.0, 0.5)), hover([3.2, 0.0, 2.0], 2.0)]
    )
    floors = {}
    for estimate in (True, False):
        imu = Imu(ImuParams(vz_bias_init_std=0.0, vz_bias_walk=0.0), np.random.default_rng(2), 1)
        imu.bias[:] = 0.1
        filt = AltitudeFilter(AltitudeFilterParams(estimate_bias=estimate), home_floor_z=0.0)
        f = fly(flight, filt, seed=11, imu=imu)
        floors[estimate] = f.est[-1].floor_z
        if estimate:
            assert f.est[-1].vz_bias == pytest.approx(0.1, abs=0.01)
        else:
            assert f.est[-1].vz_bias == 0.0
    leak = 0.1 / (2 * AltitudeFilterParams().damping * AltitudeFilterParams().correction_freq)
    assert floors[False] - 1.0 > 0.5 * leak  # the first-order filter's lag error became floor offset
    assert abs(floors[True] - 1.0) < 0.5 * (floors[False] - 1.0)


def test_takeoff_from_a_raised_floor() -> None:
    filt = AltitudeFilter(home_floor_z=1.0)
    flight = np.concatenate(
        [
            hover([3.0, 0.0, 2.0], 1.0),
            path((3.0, 0.0, 2.0, 1.0), (1.0, 0.0, 2.2, 0.6), (3.0, 0.0, 2.0, 0.6)),
            hover([3.0, 0.0, 2.0], 1.0),
        ]
    )
    f = fly(flight, filt, seed=13)
    assert f.est[-1].level_changes == 2
    assert f.est[-1].floor_z == 1.0
    assert f.err.max() < 0.05


def test_first_valid_frame_initialises_mid_air_without_a_level_change() -> None:
    filt = AltitudeFilter(home_floor_z=0.0)
    f = fly(hover([0.8, 0.0, 1.7], 1.0), filt, seed=1)
    assert not f.est[1].initialised and f.est[2].initialised and f.est[2].z == pytest.approx(1.7, abs=0.02)
    assert f.level_frames() == []


def test_blind_until_first_valid_frame_sits_on_the_home_floor() -> None:
    filt = AltitudeFilter(home_floor_z=0.5)
    e = filt.update(np.full((4, 4), np.nan), 0.0, 0.0)
    assert e.coasting and not e.initialised and e.z == 0.5 and e.floor_z == 0.5


def test_bad_input_is_refused_with_a_clear_error(filt: AltitudeFilter) -> None:
    img = np.ones((12, 20))
    with pytest.raises(ValueError, match="2-D"):
        filt.update(np.ones(5), 0.0, 0.0)
    with pytest.raises(ValueError, match="imu_vz"):
        filt.update(img, math.nan, 0.0)
    filt.update(img, 0.0, 1.0)
    with pytest.raises(ValueError, match="increase"):
        filt.update(img, 0.0, 1.0)
    with pytest.raises(ValueError, match="attitude"):
        filt.update(img, 0.0, 2.0, (math.nan, 0.0))
    with pytest.raises(ValueError, match="snap_tolerance"):
        AltitudeFilterParams(step_threshold=0.1, snap_tolerance=0.2)
    with pytest.raises(ValueError, match="home_floor_z"):
        AltitudeFilter(home_floor_z=math.inf)


def test_reset_starts_a_new_flight(filt: AltitudeFilter) -> None:
    fly(_out_and_back(1.0), filt, seed=2)
    assert filt.level_changes == 2 and len(filt.events) == 2
    filt.reset(home_floor_z=1.0)
    assert filt.level_changes == 0 and not filt.events and filt.levels == [1.0] and filt.bias == 0.0


def _park_then_take_off(filt: AltitudeFilter, parked_s: float, rest: bool) -> tuple[list[float], list[float]]:
    """Hover at 1 m, land, stand ``parked_s`` on the floor, take off to 1 m again.

    The IMU is unbiased in flight and 3 cm/s off on the ground, a bias the filter cannot
    have learnt in flight (in the SITL, parked agents' estimates drifted by 0.6 and 2 cm/s).

    Returns the estimated and true z of every frame after the second take-off began.
    """
    from sim.sensors.downward import DownwardCamera
    from tests.agents.altitude.conftest import CAMERA, PLATFORM

    cam, rng = DownwardCamera(CAMERA), np.random.default_rng(4)
    bias = 0.03
    up = path((0.8, 0.0, 0.0, 1.0), (0.8, 0.0, 1.0, 0.5))
    flight = [("air", p) for p in np.concatenate([up, hover([0.8, 0.0, 1.0], 2.0), up[::-1]])]
    flight += [("ground", np.array([0.8, 0.0, 0.0]))] * round(parked_s / DT)
    second = len(flight)
    flight += [("air", p) for p in np.concatenate([up, hover([0.8, 0.0, 1.0], 3.0)])]
    pos = np.array([p for _, p in flight])
    vel = np.gradient(pos, DT, axis=0)
    blind = np.full((CAMERA.height, CAMERA.width), np.nan)
    z_est, z_true = [], []
    for k, (where, p) in enumerate(flight):
        t = k * DT
        if where == "ground" and rest:
            e = filt.rest(t)
        else:
            depth = blind if where == "ground" else cam.render(p[None, :], np.zeros(1), PLATFORM, rng)[0]
            e = filt.update(depth, float(vel[k, 2]) + (bias if where == "ground" else 0.0), t, (0.0, 0.0))
        if k >= second:
            z_est.append(e.z)
            z_true.append(float(p[2]))
    return z_est, z_true


def test_parked_between_missions_coasting_drifts_but_resting_does_not() -> None:
    """Issue 19: minutes on the ground between two missions sent the estimate to 30-55 m.

    On the floor the camera is below its minimum depth, so ``update`` coasts on the biased
    IMU; the next take-off then takes the drifted z for a new floor level. ``rest`` (what
    the onboard loop calls while the autopilot says landed) pins z to the floor.
    """
    z_est, z_true = _park_then_take_off(AltitudeFilter(home_floor_z=0.0), 120.0, rest=False)
    assert max(abs(a - b) for a, b in zip(z_est, z_true, strict=True)) > 3.0  # the bug: out of a 3 m building
    z_est, z_true = _park_then_take_off(AltitudeFilter(home_floor_z=0.0), 120.0, rest=True)
    err = [abs(a - b) for a, b in zip(z_est, z_true, strict=True)]
    assert max(err) < 0.1
    assert max(z_est) < 3.0  # inside the arena


def test_rest_refuses_time_going_backwards(filt: AltitudeFilter) -> None:
    filt.rest(1.0)
    with pytest.raises(ValueError, match="sample times must increase"):
        filt.rest(1.0)
    with pytest.raises(ValueError, match="finite"):
        filt.rest(math.nan)


def test_rest_height_is_validated() -> None:
    with pytest.raises(ValueError, match="rest_height"):
        AltitudeFilterParams(rest_height=-0.1)
    f = AltitudeFilter(AltitudeFilterParams(rest_height=0.05), home_floor_z=1.0)
    assert f.rest(0.0).z == pytest.approx(1.05)
