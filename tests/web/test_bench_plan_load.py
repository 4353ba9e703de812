"""``coopsar bench server --plan-every/--plan-size/--plan-deadline``: the planning load's options."""

from __future__ import annotations

import pytest

from web.bench import PlanLoad


def test_plan_load_parses_sizes_and_is_off_at_zero() -> None:
    load = PlanLoad.parse(1.0, "5x50", 1.0)
    assert load == PlanLoad(1.0, 5, 50, 1.0)
    assert load.body(3) == {"uavs": 5, "tasks": 50, "deadline_s": 1.0, "seed": 3, "wait_ready_s": 0.0}
    assert PlanLoad.parse(0.0, "anything", 1.0) is None


@pytest.mark.parametrize(
    ("every", "size", "deadline", "word"),
    [(1.0, "5by50", 1.0, "--plan-size"), (1.0, "0x50", 1.0, "--plan-size"), (-1.0, "5x50", 1.0, "--plan-every"),
     (1.0, "5x50", 0.0, "--plan-deadline")],
)  # fmt: skip
def test_bad_plan_load_options_are_refused_by_name(every: float, size: str, deadline: float, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        PlanLoad.parse(every, size, deadline)
