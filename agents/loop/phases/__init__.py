"""The onboard loop's phases, one module each, behind one interface (:class:`PhaseBehaviour`).

``ground`` (ask for a task, take off when one starts), ``takeoff`` (arm, offboard, climb),
``fly`` (follow the assignment's path: policy, tracker, blocked edges, arrival), ``hover``
(hold a point), ``landing`` (timed descent, touchdown) and ``landed`` (stand on a delivery
surface, take off again). The dispatcher (:class:`agents.loop.onboard.OnboardLoop`) ticks the
current one; the link-loss and autopilot-loss failsafe is beside them
(:mod:`agents.loop.failsafe`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.loop.phases.base import PhaseBehaviour
from agents.loop.phases.fly import FlyPhase
from agents.loop.phases.ground import GroundPhase
from agents.loop.phases.hover import HoverPhase
from agents.loop.phases.landed import LandedPhase
from agents.loop.phases.landing import LandingPhase
from agents.loop.phases.takeoff import TakeoffPhase
from agents.loop.state import Phase

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop

__all__ = [
    "FlyPhase",
    "GroundPhase",
    "HoverPhase",
    "LandedPhase",
    "LandingPhase",
    "PhaseBehaviour",
    "PhaseSet",
    "TakeoffPhase",
]


@dataclass(frozen=True)
class PhaseSet:
    """One object per phase of one loop, by name and by :class:`Phase`."""

    ground: GroundPhase
    takeoff: TakeoffPhase
    fly: FlyPhase
    hover: HoverPhase
    landing: LandingPhase
    landed: LandedPhase

    @classmethod
    def build(cls, loop: OnboardLoop) -> PhaseSet:
        return cls(
            ground=GroundPhase(loop),
            takeoff=TakeoffPhase(loop),
            fly=FlyPhase(loop),
            hover=HoverPhase(loop),
            landing=LandingPhase(loop),
            landed=LandedPhase(loop),
        )

    def __getitem__(self, phase: Phase) -> PhaseBehaviour:
        return getattr(self, phase.value)
