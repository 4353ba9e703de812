"""Cooperative mapping: per-UAV scan ingest, registered merge, export and accuracy.

- :mod:`gcs.mapping.ingest` -- :class:`MapBuilder`, per-UAV voxel-grid clouds from streamed scans.
- :mod:`gcs.mapping.merge` -- prior-seeded robust ICP between two clouds, with refusal.
- :mod:`gcs.mapping.mission` -- the one call a mission makes at its end: merge every UAV's
  cloud and store the map files (layout documented there).

Heavy dependencies (open3d) are imported inside the modules that need them, not here.
"""

from gcs.mapping.ingest import IngestConfig, MapBuilder, UavMapStats

__all__ = ["IngestConfig", "MapBuilder", "UavMapStats"]
