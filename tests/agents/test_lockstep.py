"""The deployed stack in lock step: late control ticks, and the lag the loop's brakes then assume."""

from __future__ import annotations

import numpy as np

from agents.lockstep import FlightConfig, LockstepFlight, load_policy
from coopsar.scenario import Scenario


def _flight(s: Scenario, cfg: FlightConfig) -> LockstepFlight:
    home = s.uavs[0].home.position
    policy, shape = load_policy(cfg.policy)
    return LockstepFlight(s, (home[0], home[1], 1.0), 0.0, policy, shape, seed=3, cfg=cfg)


def test_late_ticks_raise_the_brakes_lag_and_it_decays_when_ticks_are_on_time(demo_scenario: Scenario) -> None:
    f = _flight(demo_scenario, FlightConfig(policy="apf", late_tick_p=1.0, late_tick_max_s=0.6))
    for _ in range(3):
        f.tick()  # every tick late: 2 to 9 control ticks missed before it
    assert f.late_ticks == 3
    assert 0.0 < f.loop.lag_s <= f.loop.cfg.max_lag_s
    assert f.loop.safety.lag_s == f.loop.lag_s
    assert f.loop.safety.config.response_s > f.loop.safety.base_config.response_s
    on_time = _flight(demo_scenario, FlightConfig(policy="apf"))
    for _ in range(30):
        on_time.tick()
    assert on_time.loop.lag_s == 0.0 and on_time.loop.safety.config is on_time.loop.safety.base_config
    f.cfg = FlightConfig(policy="apf")  # the CPU is back: ticks on time again
    for _ in range(int(2.5 * f.cfg.rate_hz)):
        f.tick()
    assert f.loop.lag_s == 0.0 and np.isfinite(f.position).all()
