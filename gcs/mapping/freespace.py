"""Free-space consistency of an alignment: does one UAV's surface sit where the other's rays passed?

Scores such as :func:`gcs.mapping.merge.structure_score` count the points of one cloud that
land on the other's surfaces. With partial overlap in a self-similar building (generated
rooms of one width, a regular pillar field), a wrong alignment that lays one UAV's half of
the building over the other's half can land more points on surfaces than the right one,
whose non-overlapping parts land on nothing. What the right alignment never does is put a
surface where the other UAV's LiDAR saw through: a wall across a doorway the other UAV
looked through, a pillar in the middle of an aisle it scanned. That is the free-space test
of occupancy mapping, and it needs nothing a merge does not already have: each point's
view direction (:meth:`gcs.mapping.ingest.MapBuilder.views`, towards the sensor that saw it)
says which side of the surface a ray came from, so the space a short way along it is known
to be empty.

*Free samples* are taken at a few fixed depths along each point's view (0.2 to 0.5 m: the
sensor was at least that far away, since a UAV keeps its radius from walls and flies above
the floor; deeper carving would need each ray's length, which the voxel map does not keep),
and dropped where the cloud itself has a point nearby (a corner, an object in front of the
surface). A *conflict* is a point of one cloud within ``radius`` of the other's free sample
whose surface the ray crosses steeply (normal within 60 degrees of the ray): a ray grazing
a floor or a wall runs a few centimetres above it for metres, and a surface it grazes is
not contradicted by it. The conflict of an alignment is the mean of the two directions'
shares (source points in target free space; source free space occupied by target points).
A symmetric hall's alternatives have none, and stay ambiguous; a near-symmetric building's
wrong copy has many, where the right alignment has almost none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

F64 = NDArray[np.float64]

#: Depths (m) along each view at which free samples are taken.
DEPTHS = (0.2, 0.35, 0.5)
#: A conflict needs the ray to cross the surface at least this steeply (cos of the angle to its normal).
MIN_CROSSING_COS = 0.5


@dataclass(frozen=True)
class FreeSpace:
    """Points known to be empty, with the direction of the ray that passed through each.

    Attributes:
        samples: ``(K, 3)`` positions in free space.
        rays: ``(K, 3)`` unit directions of those rays (pointing towards the sensor).
    """

    samples: F64
    rays: F64

    def moved(self, t: F64) -> FreeSpace:
        """The same free space under a 4x4 rigid transform."""
        r = t[:3, :3]
        return FreeSpace(self.samples @ r.T + t[:3, 3], self.rays @ r.T)


def free_space(
    points: F64, views: F64, own_tree: cKDTree, clear: float, depths: tuple[float, ...] = DEPTHS
) -> FreeSpace:
    """Free samples of one cloud: ``depths`` along each point's view, away from its own points.

    Args:
        points: ``(N, 3)`` cloud.
        views: ``(N, 3)`` directions towards the sensor; zero (or not finite) where unknown.
        own_tree: k-d tree of ``points`` (samples within ``clear`` of any point are dropped:
            the corner of a room, an object standing in front of a wall).
        clear: that distance, metres.
        depths: distances along the view, metres.
    """
    v = np.nan_to_num(np.asarray(views, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    norm = np.linalg.norm(v, axis=1)
    ok = norm > 0.5
    p, u = points[ok], v[ok] / norm[ok, None]
    if len(p) == 0 or not depths:
        return FreeSpace(np.zeros((0, 3)), np.zeros((0, 3)))
    samples = np.concatenate([p + u * d for d in depths])
    rays = np.tile(u, (len(depths), 1))
    d, _ = own_tree.query(samples, distance_upper_bound=clear, workers=-1)
    keep = ~np.isfinite(d)
    return FreeSpace(samples[keep], rays[keep])


def crossing_share(
    points: F64, normals: F64, free: FreeSpace, free_tree: cKDTree, radius: float, min_cos: float = MIN_CROSSING_COS
) -> float:
    """Share of ``points`` that lie within ``radius`` of a free sample whose ray crosses their surface.

    Points and free space must be in one frame; ``free_tree`` indexes ``free.samples``.
    """
    if len(points) == 0 or len(free.samples) == 0:
        return 0.0
    d, i = free_tree.query(points, distance_upper_bound=radius, workers=-1)
    hit = np.isfinite(d)
    cos = np.abs(np.einsum("ij,ij->i", normals[hit], free.rays[i[hit]]))
    return float(np.count_nonzero(cos >= min_cos)) / len(points)


def occupied_share(
    free: FreeSpace, points_tree: cKDTree, normals: F64, radius: float, min_cos: float = MIN_CROSSING_COS
) -> float:
    """Share of free samples with a point (of the tree's cloud) within ``radius`` whose surface the ray crosses."""
    if len(free.samples) == 0:
        return 0.0
    d, i = points_tree.query(free.samples, distance_upper_bound=radius, workers=-1)
    hit = np.isfinite(d)
    cos = np.abs(np.einsum("ij,ij->i", normals[i[hit]], free.rays[hit]))
    return float(np.count_nonzero(cos >= min_cos)) / len(free.samples)


def refutes(conflict: float, other: float, ratio: float, margin: float) -> bool:
    """Whether an alignment with ``conflict`` is contradicted by the free space next to one with ``other``.

    It must conflict ``ratio`` times as much and by ``margin`` more: both clouds carry a little
    conflict even at the truth (mixed voxels at thin slabs, sensor noise), and two alignments
    that are both nearly clean (a truly symmetric hall) must not be told apart by noise.
    """
    return conflict >= ratio * other and conflict - other >= margin
