"""The arena drawn in viser: floor grid, bounds, and every box as a batched mesh."""

from __future__ import annotations

import numpy as np
import viser
from numpy.typing import NDArray

from coopsar.scenario import Scenario
from web.scene.colors import BOX_KIND
from web.scene.config import SceneConfig


def unit_cube() -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """Vertices and outward-wound triangles of the cube ``[-0.5, 0.5]^3``."""
    idx = np.arange(8)
    verts = np.stack([idx & 1, (idx >> 1) & 1, (idx >> 2) & 1], axis=1).astype(np.float32) - 0.5
    faces = np.array(
        [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 5], [0, 5, 4],
         [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]],
        dtype=np.uint32,
    )  # fmt: skip
    return verts, faces


class ArenaView:
    """Walls/obstacles and platforms as two batched meshes (one draw call each), a grid.

    Args:
        scene: the viser scene to draw into.
        config: scene settings.
    """

    def __init__(self, scene: viser.SceneApi, config: SceneConfig) -> None:
        self._scene = scene
        self._config = config
        self._handles: list[viser.SceneNodeHandle] = []

    def draw(self, scenario: Scenario) -> None:
        """(Re)draw the arena of ``scenario``."""
        for h in self._handles:
            h.remove()
        self._handles.clear()
        lo, hi = np.array(scenario.arena.min), np.array(scenario.arena.max)
        size = hi - lo
        centre = (lo + hi) / 2.0
        self._handles.append(
            self._scene.add_grid(
                "/arena/grid",
                width=float(size[0]),
                height=float(size[1]),
                position=(float(centre[0]), float(centre[1]), float(lo[2]) - 0.001),
                cell_size=0.5,
                cell_color=(170, 170, 170),
                section_color=(110, 110, 110),
                section_size=1.0,
                plane="xy",
            )
        )
        verts, faces = unit_cube()
        solid = [b for b in scenario.arena.boxes if b.kind != "platform"]
        floors = [b for b in scenario.arena.boxes if b.kind == "platform"]
        for name, boxes, opacity in (("solid", solid, self._config.wall_opacity), ("platforms", floors, 1.0)):
            if not boxes:
                continue
            bmin = np.array([b.min for b in boxes], dtype=np.float32)
            bmax = np.array([b.max for b in boxes], dtype=np.float32)
            colors = np.array([BOX_KIND[b.kind] for b in boxes], dtype=np.uint8)
            n = len(boxes)
            self._handles.append(
                self._scene.add_batched_meshes_simple(
                    f"/arena/{name}",
                    vertices=verts,
                    faces=faces,
                    batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (n, 1)),
                    batched_positions=(bmin + bmax) / 2.0,
                    batched_scales=bmax - bmin,
                    batched_colors=colors,
                    batched_opacities=np.full(n, opacity, dtype=np.float32) if opacity < 1.0 else None,
                    flat_shading=True,
                    side="double",
                    lod="off",
                )
            )
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        seg = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
        seg3 = np.concatenate([seg, np.full((4, 2, 1), lo[2])], axis=2).astype(np.float32)
        self._handles.append(self._scene.add_line_segments("/arena/bounds", seg3, colors=(90, 90, 90), thickness=0.02))
