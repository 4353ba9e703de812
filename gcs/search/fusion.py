"""Fusion of detections across UAVs and passes into tracked targets with a confidence.

A detection joins the nearest track within :attr:`FusionConfig.gate` metres (else it starts
one). A track keeps, per source (a UAV's live cloud, or the final merged map), its latest
detection: each source's cloud only grows, so its latest detection supersedes its earlier
ones and counting them again would inflate the confidence. The track's position is the
confidence-weighted mean over sources, except that once the final merged map has seen it,
that detection (all UAVs' points, registered) is the position. Its kind is the
confidence-weighted vote. Its confidence is ``1 - prod(1 - c_i)`` over the sources: two
UAVs that independently see the same thing make it surer than either alone.

:meth:`TargetTracker.update` returns what changed as ``("target_found" | "target_updated",
track)`` pairs, the events the server publishes; :meth:`TargetTracker.supersede` (after the
final map) ``("target_withdrawn", track)`` for live-only tracks the final map contradicts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.search.detect import Detection

FINAL = "final map"


@dataclass(frozen=True)
class FusionConfig:
    """Attributes:
    gate: a detection within this horizontal distance of a track is the same target, m.
    move: a track whose position moves more than this reports an update, m.
    """

    gate: float = 0.6
    move: float = 0.05


@dataclass
class Track:
    """One target as the ground station believes it.

    Attributes:
        id: ``t1``, ``t2``... in order of discovery.
        kind, pose: the vote of its detections.
        position: world frame, the footprint centre on its support.
        confidence: in ``(0, 1)``.
        sources: source (UAV id or :data:`FINAL`) -> its latest detection.
        first_seen: mission time of the first detection, s; ``first_by``: who saw it.
        last_seen: mission time of the latest detection, s.
        status: ``detected``, ``confirmed`` or ``rejected`` (the operator's word).
    """

    id: str
    kind: str
    pose: str | None
    position: tuple[float, float, float]
    confidence: float
    first_seen: float
    first_by: str
    last_seen: float
    sources: dict[str, Detection] = field(default_factory=dict)
    status: str = "detected"

    @property
    def seen_by(self) -> list[str]:
        return sorted(s for s in self.sources if s != FINAL)

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "pose": self.pose,
            "position": [round(v, 4) for v in self.position],
            "confidence": round(self.confidence, 4),
            "seen_by": self.seen_by,
            "on_final_map": FINAL in self.sources,
            "first_seen": round(self.first_seen, 3),
            "first_by": self.first_by,
            "last_seen": round(self.last_seen, 3),
            "status": self.status,
        }


class TargetTracker:
    """The fused targets of one mission."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self.tracks: list[Track] = []

    def update(self, source: str, detections: list[Detection], t: float) -> list[tuple[str, Track]]:
        """Fuse one source's detections at mission time ``t``; return the events.

        ``source`` is the UAV whose cloud was searched, or :data:`FINAL`. Its detections
        replace the ones it gave before (its cloud has only grown since).
        """
        events: list[tuple[str, Track]] = []
        before = {tr.id: (tr.kind, tr.position, tr.confidence, set(tr.sources)) for tr in self.tracks}
        for tr in self.tracks:
            tr.sources.pop(source, None)
        touched: dict[str, Track] = {}
        for d in sorted(detections, key=lambda d: -d.confidence):
            tr = self._nearest(d, exclude=touched)
            if tr is None:
                tr = Track(
                    id=f"t{len(self.tracks) + 1}",
                    kind=d.kind,
                    pose=d.pose,
                    position=d.position,
                    confidence=d.confidence,
                    first_seen=t,
                    first_by=source,
                    last_seen=t,
                )
                self.tracks.append(tr)
            tr.sources[source] = d
            tr.last_seen = t
            touched[tr.id] = tr
        for tr in self.tracks:
            if tr.sources:
                self._refresh(tr)
        for tr in touched.values():
            if tr.id not in before:
                events.append(("target_found", tr))
            else:
                kind, pos, conf, sources = before[tr.id]
                moved = math.dist(pos, tr.position) > self.config.move
                new_source = source not in sources  # a new UAV, or the final map, has seen it
                if moved or new_source or kind != tr.kind or abs(conf - tr.confidence) > 0.02:
                    events.append(("target_updated", tr))
        return events

    def _nearest(self, d: Detection, exclude: dict[str, Track]) -> Track | None:
        best, best_d = None, self.config.gate
        for tr in self.tracks:
            if tr.id in exclude:
                continue
            dist = math.hypot(tr.position[0] - d.position[0], tr.position[1] - d.position[1])
            if dist <= best_d:
                best, best_d = tr, dist
        return best

    @staticmethod
    def _refresh(tr: Track) -> None:
        dets = list(tr.sources.values())
        votes: dict[tuple[str, str | None], float] = {}
        for d in dets:
            votes[(d.kind, d.pose)] = votes.get((d.kind, d.pose), 0.0) + d.confidence
        tr.kind, tr.pose = max(votes, key=lambda k: votes[k])
        if FINAL in tr.sources:
            tr.position = tr.sources[FINAL].position
        else:
            w = np.array([d.confidence for d in dets])
            p = np.array([d.position for d in dets])
            tr.position = tuple(float(v) for v in (w @ p) / w.sum())  # type: ignore[assignment]
        tr.confidence = float(1.0 - np.prod([1.0 - min(d.confidence, 0.99) for d in dets]))

    def supersede(self, sources: list[str]) -> list[tuple[str, Track]]:
        """The final map holds ``sources``' clouds (registered): their live detections of what the
        final map did not find are withdrawn (``target_withdrawn`` once a track has no source
        left). Live clouds are placed by the prior, the final map by the registration: where
        they disagree, the final map is right. Tracks the final map found keep their sources
        (who saw it, and when)."""
        events: list[tuple[str, Track]] = []
        for tr in self.tracks:
            if FINAL in tr.sources or not tr.sources:
                continue
            for src in sources:
                tr.sources.pop(src, None)
            if tr.sources:
                self._refresh(tr)
            else:
                events.append(("target_withdrawn", tr))
        return events

    def current(self, final_only: bool = False) -> list[Track]:
        """Tracks with any source (``final_only``: those the final merged map holds), not rejected."""
        return [
            tr
            for tr in self.tracks
            if tr.sources and tr.status != "rejected" and (not final_only or FINAL in tr.sources)
        ]
