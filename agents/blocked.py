"""Blocked-edge detection onboard: no progress on one graph edge for too long is reported, once.

The loop's own stall rule (``LoopConfig.stall_s``, a few seconds) hands a stuck policy over
to straight tracking; when even that makes no headway the edge is physically blocked (an
obstacle that is not in the map, a door the safety layer will not pass). Waiting for the
mission's time limit would hide it, so :class:`EdgeWatch` tells the loop to report the edge
to the ground station (:class:`coopsar.protocol.Blocked`), which marks it blocked for the
UAV's class and re-plans with another route or another UAV.

Only flying time counts: a hold, a start delay or a link-loss hover in between does not
make an edge look blocked (a gap of more than ``max_gap_s`` between two updates shifts the
window forward by that gap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class BlockedConfig:
    """When an edge counts as blocked.

    Attributes:
        after_s: no ``progress_m`` closer to the edge's end node for this long (vehicle time
            spent flying that edge), seconds. Above the loop's ``stall_s`` (tracking gets its
            chance first) and well inside the 15 s the issue allows for a report.
        progress_m: getting this much closer to the node counts as progress, metres.
        max_gap_s: a gap between two updates longer than this (the UAV was not flying the
            edge: hold, start delay, link loss) is not counted, seconds.
    """

    after_s: float = 10.0
    progress_m: float = 0.3
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        if not self.after_s > 0.0:
            raise ValueError(f"after_s must be > 0 s, got {self.after_s}")
        if not self.progress_m > 0.0:
            raise ValueError(f"progress_m must be > 0 m, got {self.progress_m}")
        if not self.max_gap_s > 0.0:
            raise ValueError(f"max_gap_s must be > 0 s, got {self.max_gap_s}")


EdgeKey = tuple[str, int, int]
"""``(mission id, assignment id, index of the edge's end node in the path)``."""


@dataclass(frozen=True)
class BlockedEdge:
    """An edge the UAV could not fly: from ``from_node`` (last node passed) to ``to_node``."""

    key: EdgeKey
    from_node: str
    to_node: str
    stalled_s: float
    distance_m: float


class EdgeWatch:
    """Progress along the current edge; :meth:`update` returns a :class:`BlockedEdge` once per edge."""

    def __init__(self, config: BlockedConfig | None = None) -> None:
        self.config = config or BlockedConfig()
        self.reported: set[EdgeKey] = set()
        self._key: EdgeKey | None = None
        self._best = math.inf
        self._since = 0.0
        self._last_t: float | None = None

    def reset(self) -> None:
        """Forget everything (a new mission: its assignment ids start again from 1)."""
        self.reported.clear()
        self._key, self._best, self._last_t = None, math.inf, None

    def update(
        self,
        key: EdgeKey,
        from_node: str | None,
        to_node: str | None,
        position: NDArray[np.float64],
        target: NDArray[np.float64],
        t: float,
    ) -> BlockedEdge | None:
        """Feed one flying tick on edge ``key``; a :class:`BlockedEdge` when it just became blocked.

        Args:
            key: which edge of which assignment is being flown.
            from_node, to_node: its node ids (an edge without both is never reported).
            position: the UAV's estimated position (world).
            target: the end node's position (world).
            t: vehicle time, seconds.
        """
        cfg = self.config
        dist = float(np.linalg.norm(np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)))
        if key != self._key:
            self._key, self._best, self._since = key, dist, t
        elif self._last_t is not None and t - self._last_t > cfg.max_gap_s:
            self._since += t - self._last_t  # time not spent flying this edge does not count
        self._last_t = t
        if dist < self._best - cfg.progress_m:
            self._best, self._since = dist, t
            return None
        stalled = t - self._since
        if stalled < cfg.after_s or key in self.reported or from_node is None or to_node is None:
            return None
        self.reported.add(key)
        return BlockedEdge(key, from_node, to_node, round(stalled, 3), round(dist, 3))
