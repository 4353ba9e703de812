"""Binary PLY export (and import) of point clouds: x, y, z float32 and optional RGB."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def ply_bytes(points: NDArray[np.floating], colors: NDArray[np.integer] | None = None) -> bytes:
    """Encode ``(N, 3)`` points (and ``(N, 3)`` uint8 colours) as binary little-endian PLY."""
    pts = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}"]
    header += ["property float x", "property float y", "property float z"]
    if colors is not None:
        cols = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(cols) != len(pts):
            raise ValueError(f"{len(cols)} colours for {len(pts)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    rec = np.empty(len(pts), dtype=fields)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if colors is not None:
        rec["red"], rec["green"], rec["blue"] = cols[:, 0], cols[:, 1], cols[:, 2]
    return ("\n".join([*header, "end_header"]) + "\n").encode("ascii") + rec.tobytes()


def read_ply(data: bytes) -> tuple[NDArray[np.float32], NDArray[np.uint8] | None]:
    """Decode what :func:`ply_bytes` writes (binary little-endian, float xyz, optional uchar RGB).

    Raises:
        ValueError: for other PLY layouts or a truncated body.
    """
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError("not a PLY file")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError("only binary little-endian PLY is supported")
    count = next(int(line.split()[2]) for line in lines if line.startswith("element vertex"))
    props = [line.split()[1:] for line in lines if line.startswith("property")]
    kinds = {"float": "<f4", "uchar": "u1", "double": "<f8"}
    fields = [(name, kinds[t]) for t, name in props]
    body = data[end + len(b"end_header\n") :]
    rec = np.frombuffer(body, dtype=fields, count=count)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
    names = {n for n, _ in fields}
    cols = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1) if {"red", "green", "blue"} <= names else None
    return pts, cols
