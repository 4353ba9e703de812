"""Target markers in the 3-D scene: a box the size of the kind at each detected target, a label
with kind, id and confidence, coloured by the operator's review (detected magenta, a colour
nothing else in the scene uses; confirmed green; the marker of a rejected or withdrawn target
is removed)."""

from __future__ import annotations

import threading
from typing import Any

import viser

from coopsar.objects import DEFAULT_SIZES

COLORS = {"detected": (230, 0, 200), "confirmed": (40, 170, 60)}


def _size(target: dict[str, Any]) -> tuple[float, float, float]:
    key = f"mannequin/{target.get('pose') or 'lying'}" if target.get("kind") == "mannequin" else "box"
    return DEFAULT_SIZES.get(key, DEFAULT_SIZES["box"])


class TargetMarkers:
    """The scene's target markers (one set for the mission shown), under ``/targets``."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self._handles: dict[str, tuple[Any, Any]] = {}
        self._lock = threading.Lock()

    @property
    def shown(self) -> list[str]:
        """Ids of the targets with a marker."""
        with self._lock:
            return sorted(self._handles)

    def show(self, target: dict[str, Any]) -> None:
        """Add or move the marker of one target (the ``target`` of a target event)."""
        tid = str(target["id"])
        with self._lock:
            old = self._handles.pop(tid, None)
            if old is not None:
                old[0].remove()  # the label is its child: removed with it
            status = target.get("status", "detected")
            if status in ("rejected", "withdrawn"):
                return
            length, width, height = _size(target)
            x, y, z = (float(v) for v in target["position"])
            box = self._scene.add_box(
                f"/targets/{tid}",
                color=COLORS.get(status, COLORS["detected"]),
                dimensions=(length, width, height),
                position=(x, y, z + height / 2),
            )
            text = f"{target.get('kind')} {tid} {float(target.get('confidence', 0.0)):.2f}"
            label = self._scene.add_label(f"/targets/{tid}/label", text, position=(0.0, 0.0, height / 2 + 0.15))
            self._handles[tid] = (box, label)

    def clear(self) -> None:
        with self._lock:
            for box, _label in self._handles.values():
                box.remove()
            self._handles.clear()
