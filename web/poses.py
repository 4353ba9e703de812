"""The fleet's last reported poses as arrays: which UAVs a new report can matter to.

The separation guard decides on every telemetry report, only for the reporting UAV's
pairs (:func:`gcs.separation.decide` with ``focus``). Building every UAV's track for that
was half the server's time at 50 UAVs and 20 Hz (``coopsar bench server``, py-spy). The
table keeps positions, velocities and report times in numpy rows, one per UAV of the
scenario, so the UAVs within reach of the reporting one (:func:`gcs.separation.within_reach`)
are found in one vectorised pass and only those get a track.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from coopsar import protocol as proto
from gcs.separation import SeparationConfig

if TYPE_CHECKING:
    from coopsar.schema import UAV


class _Live(Protocol):
    telemetry: proto.Telemetry | None
    received_at: float | None


class PoseTable:
    """One row per scenario UAV: its last report's position, velocity and arrival time.

    Rows are written by :meth:`update` (one UAV, on its report) or :meth:`refresh` (all,
    from the runtime's live state); a UAV with no report has arrival time ``-inf``.
    """

    def __init__(self, uavs: Sequence[UAV]) -> None:
        self.uavs = uavs
        self.index = {u.id: i for i, u in enumerate(uavs)}
        n = len(uavs)
        self.radius = np.array([u.radius for u in uavs], dtype=float)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.received = np.full(n, -np.inf)

    def update(self, uav_id: str, live: _Live | None) -> None:
        """Copy one UAV's live state into its row (a UAV outside the scenario is ignored)."""
        i = self.index.get(uav_id)
        if i is None:
            return
        if live is None or live.telemetry is None or live.received_at is None:
            self.received[i] = -np.inf
            return
        self.pos[i] = live.telemetry.position
        self.vel[i] = live.telemetry.velocity
        self.received[i] = live.received_at

    def refresh(self, live: Mapping[str, _Live]) -> None:
        """Copy every UAV's live state into the table."""
        for u in self.uavs:
            self.update(u.id, live.get(u.id))

    def near(
        self, focus: str, now: float, timeout_s: float, extrapolate_s: float, cfg: SeparationConfig
    ) -> list[int] | None:
        """Rows (in scenario order) with a report fresher than ``timeout_s`` within reach of
        ``focus`` at ``now``, poses carried forward along their velocity for at most
        ``extrapolate_s``; the focus is among them. None when the focus has no fresh report.
        """
        f = self.index.get(focus)
        age = now - self.received
        fresh = age <= timeout_s
        if f is None or not fresh[f]:
            return None
        ahead = np.minimum(np.where(fresh, age, 0.0), extrapolate_s)
        pos = self.pos + self.vel * ahead[:, None]
        extent = self.radius + cfg.horizon_s * np.maximum(np.hypot(self.vel[:, 0], self.vel[:, 1]), cfg.resume_speed)
        gap = np.hypot(pos[:, 0] - pos[f, 0], pos[:, 1] - pos[f, 1])
        keep = fresh & (gap < extent + extent[f] + cfg.margin_m + cfg.release_m)
        keep[f] = True
        return np.flatnonzero(keep).tolist()


__all__ = ["PoseTable"]
