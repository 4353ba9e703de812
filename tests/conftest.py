"""Shared fixtures: the shipped scenarios, loaded once per session."""

from __future__ import annotations

import pytest

from coopsar.scenario import Scenario, load_scenario, shipped_scenario


@pytest.fixture(scope="session")
def sapience() -> Scenario:
    return load_scenario(shipped_scenario("sapience"))


@pytest.fixture(scope="session")
def demo_scenario() -> Scenario:
    return load_scenario(shipped_scenario("demo"))
