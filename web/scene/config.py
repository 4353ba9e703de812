"""Settings of the 3-D scene: how things look and how much history it keeps."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SceneConfig:
    """Documented knobs of the viser scene.

    Attributes:
        host: interface viser binds to; loopback so only the app's proxy reaches it.
        port: viser port; 0 lets the OS choose (read back with ``SceneServer.port``).
        node_height: height above the floor of a node added by clicking the floor, metres.
        node_radius: drawn radius of graph nodes, metres.
        trail_length: positions kept per UAV trail.
        trail_min_step: a new trail point is kept only after moving this far, metres.
        cloud_chunk_merge: live-cloud chunks per UAV before the oldest are merged into one block.
        cloud_max_points: live points kept per UAV; the oldest blocks are dropped beyond it.
        map_point_size: default point size of the merged map, metres.
        wall_opacity: opacity of walls, so nodes behind them stay visible.
        gizmo_scale: size of the drag gizmo, metres.
    """

    host: str = "127.0.0.1"
    port: int = 0
    node_height: float = 1.0
    node_radius: float = 0.14
    trail_length: int = 600
    trail_min_step: float = 0.05
    cloud_chunk_merge: int = 40
    cloud_max_points: int = 400_000
    map_point_size: float = 0.03
    wall_opacity: float = 0.5
    gizmo_scale: float = 0.9
