"""Mission recordings in a standard format: MCAP files with Foxglove's well-known JSON schemas.

:func:`export_mission` builds one from the store and the scan log after the fact (see
:mod:`gcs.recording.mcap_export` for what is and is not recorded); ``coopsar log export
MISSION --mcap`` and ``GET /api/missions/{id}/recording.mcap`` call it.
"""

from gcs.recording.mcap_export import RecordingStats, UnknownMission, export_mission

__all__ = ["RecordingStats", "UnknownMission", "export_mission"]
