"""Shared fixtures (the shipped scenarios, loaded once per session), the suite's thread counts,
and how ``make test`` spreads the files over its two workers (``pytest -n 2 --dist loadgroup``).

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

# Files whose tests share one live server and run in order across modules: one worker takes them all.
_ONE_WORKER = ("tests/web/browser/",)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Group each test with its file, so a worker runs a whole module in order (module fixtures,
    tests that go on from the previous one), and the browser package with itself."""
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        group = next((prefix for prefix in _ONE_WORKER if path.startswith(prefix)), path)
        item.add_marker(pytest.mark.xdist_group(group))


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
