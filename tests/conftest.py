"""Shared fixtures (the shipped scenarios, loaded once per session) and the suite's thread counts.

The suite runs torch and numba on one compute thread (the machine is shared; two threads
thrash). They are chosen here, once, before any test module imports numba, through
:func:`coopsar.threads.use_threads`; no test or conftest writes ``NUMBA_*`` variables.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from coopsar.scenario import Scenario, load_scenario, shipped_scenario
from coopsar.threads import use_threads

use_threads(1)


@pytest.fixture(autouse=True)
def _one_compute_thread() -> Iterator[None]:
    """Give back any extra threads a test asked for, so the next test starts on one."""
    yield
    use_threads(1)


@pytest.fixture(scope="session")
def sapience() -> Scenario:
    return load_scenario(shipped_scenario("sapience"))


@pytest.fixture(scope="session")
def demo_scenario() -> Scenario:
    return load_scenario(shipped_scenario("demo"))
