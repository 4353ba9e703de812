"""Planning fallbacks are alerts (issue 19): the mission goes on, and the operator is told it is not as planned."""

from __future__ import annotations

import numpy as np
import pytest

from coopsar import protocol as proto
from gcs.allocation import registry
from gcs.mission.events import SEVERITY, severity_of


def test_an_allocator_that_fails_is_a_warning_and_the_uav_still_gets_a_task(rig) -> None:
    m = rig.mission("mapping")

    class Crashing:
        name = "crashing"

        def reset(self) -> None: ...

        def allocate(self, state):
            raise RuntimeError("model exploded")

    m.allocator = Crashing()
    m.set_online("uav1", True)
    m.start()
    out = m.handle_request("uav1", proto.TaskRequest(request_id=1))
    assert isinstance(out[0][1], proto.Assignment), "a planning failure must not ground the UAV"
    (err,) = rig.kinds("allocator_error")
    assert err.severity == "warning" and "model exploded" in err.data["error"]
    (override,) = rig.kinds("allocator_override")
    assert override.data["task"] == out[0][1].task


def test_gat_that_cannot_load_falls_back_with_a_warning(rig, monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(**_kw):
        raise FileNotFoundError("no weights at /nowhere/gat.pt")

    monkeypatch.setitem(registry.FACTORIES, "gat", missing)
    m = rig.mission("mapping", allocator="gat")
    assert m.record.allocator == "greedy" and m.record.requested_allocator == "gat"
    (fb,) = rig.kinds("allocator_fallback")
    assert fb.severity == "warning" and "/nowhere/gat.pt" in fb.data["error"]
    stored = rig.store.events(None, 0, 1000, "allocator_fallback")
    assert [e.severity for e in stored] == ["warning"]  # read back from SQLite with its severity


def test_severities_are_known_values_and_default_to_info() -> None:
    assert set(SEVERITY.values()) <= {"info", "warning", "critical"}
    assert severity_of("task_assigned") == "info"
    assert severity_of("pose_out_of_arena") == "critical"
    from gcs.mission.records import Event

    with pytest.raises(ValueError, match="severity"):
        Event(0.0, "x", severity="loud")
    assert np.isfinite(Event(0.0, "link_silent").t) and Event(0.0, "link_silent").severity == "warning"
