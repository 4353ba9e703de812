"""The interface every phase of the onboard loop implements."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Protocol

from agents.autopilot import Telemetry
from agents.loop.state import Phase

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class PhaseBehaviour(Protocol):
    """One phase: what a tick does while :attr:`OnboardLoop.phase` is :attr:`phase`.

    A phase object is built once per loop with the loop it belongs to (the shared state:
    pose, frame, job, autopilot, link, events) and keeps its own bookkeeping. ``tick`` runs
    once per control tick while the loop is in ``phase``; it streams this tick's setpoint
    and may move the loop to another phase, through that phase's entry method (for example
    :meth:`HoverPhase.enter`, :meth:`LandingPhase.begin`, :meth:`TakeoffPhase.begin`).
    """

    phase: ClassVar[Phase]

    def tick(self, tel: Telemetry, t: float) -> None:
        """One control tick at vehicle time ``t`` with this tick's autopilot telemetry ``tel``."""
        ...


class PhaseBase:
    """Holds the loop a phase belongs to."""

    phase: ClassVar[Phase]

    def __init__(self, loop: OnboardLoop) -> None:
        self.loop = loop
