"""A write the store could not save reaches the operator: a critical ``store_write_failed`` event."""

from __future__ import annotations

import asyncio
from pathlib import Path

from tests.web.conftest import make_settings
from tests.web.test_integration import run_async
from web.runtime import Runtime


def test_a_lost_store_write_raises_a_critical_event_once_per_burst(tmp_path: Path) -> None:
    rt = Runtime(make_settings(tmp_path))

    async def main() -> tuple[list, dict]:
        for seq in (999_998, 999_999):  # acks of events that do not exist: foreign-key failures, two batches
            rt.store.ack_alert(seq, 1.0, "operator")
            settled = asyncio.get_running_loop().create_future()
            rt.store.when_written(lambda f=settled: f.set_result(None), settled.set_result)
            assert isinstance(await settled, Exception), "the write failed: its acknowledgement must not run"
            for _ in range(50):  # the report is scheduled on the loop after the batch's callbacks
                if rt.bus.recent(kind="store_write_failed"):
                    break
                await asyncio.sleep(0.01)
        await asyncio.sleep(0.05)
        return rt.bus.recent(kind="store_write_failed"), rt.store.alert_acks()

    try:
        events, acks = run_async(main())
    finally:
        rt.store.close()
        rt.scanlog.close()
    assert acks == {}
    assert len(events) == 1, "one event for a burst of failures, not one per lost write"
    (e,) = events
    assert e.severity == "critical"
    assert "1 store write(s) not saved" in e.data["message"] and "IntegrityError" in e.data["message"]
