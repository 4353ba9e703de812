"""Missions: mapping and delivery on the shared engine in :mod:`gcs.mission.base`."""

from gcs.mission.base import Command, Mission, MissionConfig, MissionInputError, TransitionError
from gcs.mission.delivery import DeliveryMission
from gcs.mission.events import EventBus
from gcs.mission.factory import build_allocator, create_mission, restore_mission
from gcs.mission.mapping import MappingMission
from gcs.mission.records import Event, MissionState

__all__ = [
    "Command",
    "DeliveryMission",
    "Event",
    "EventBus",
    "MappingMission",
    "Mission",
    "MissionConfig",
    "MissionInputError",
    "MissionState",
    "TransitionError",
    "build_allocator",
    "create_mission",
    "restore_mission",
]
