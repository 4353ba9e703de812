"""Faults the demo injects, and how they are written on its command line.

Three kinds, each a frozen dataclass the runner's fault schedule acts on:

* :class:`Fault` (``--kill-agent UAV[@TASKS]``): SIGKILL one UAV's agent once a mission has
  ``after_tasks`` tasks done; the agent stays dead (the companion computer is gone).
* :class:`ServerKill` (``--kill-server T``): SIGKILL the ground station ``at_s`` mission
  seconds after a mission started, then start it again on the same database and data
  directory, on the same port, ``pause_s`` wall seconds later.
* :class:`LinkOutage` (``--link-outage UAV@T:D``): the UAV's drone link goes silent for
  ``duration_s`` mission seconds from ``at_s`` (see :mod:`coopsar.demo.relay` for how).
* :class:`GraphEditStep` (the soak only): a waypoint-graph edit between two missions.

Times are mission seconds (wall seconds times the speed factor, like ``--timeout``)
counted from the start of the mission at index ``mission`` of the run's sequence (0, the
first, for the command-line forms: "T seconds into the run"). The ``parse_*`` functions
raise :class:`ValueError` naming the flag, the bad text and the form it should have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Fault:
    """Kill one UAV's agent (SIGKILL, no goodbye) once the mission has ``after_tasks`` tasks done.

    ``mission`` is the scenario mission id (``mapping``) whose first run gets the fault, or
    ``index`` (when not None) the position in the run's sequence.
    """

    uav: str
    after_tasks: int = 2
    mission: str = "mapping"
    index: int | None = None


@dataclass(frozen=True)
class ServerKill:
    """SIGKILL the ground station ``at_s`` mission seconds into mission ``mission``; restart after ``pause_s``."""

    at_s: float
    pause_s: float = 3.0
    mission: int = 0


@dataclass(frozen=True)
class LinkOutage:
    """Silence ``uav``'s drone link for ``duration_s`` from ``at_s`` mission seconds into mission ``mission``."""

    uav: str
    at_s: float
    duration_s: float
    mission: int = 0


def _seconds(flag: str, text: str, what: str, form: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{flag}: {what} must be a number of seconds, got {text!r} (form: {form})") from None
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{flag}: {what} must be a finite number of seconds >= 0, got {text!r} (form: {form})")
    return value


def parse_fault(text: str) -> Fault:
    """``UAV[@TASKS]`` -> :class:`Fault` (kill UAV's agent after TASKS tasks of the first mission).

    Raises:
        ValueError: for a malformed spec.
    """
    uav, _, n = text.partition("@")
    if not uav:
        raise ValueError(f"--kill-agent: fault must be UAV[@TASKS], got {text!r}")
    if n and not n.isdigit():
        raise ValueError(f"--kill-agent: fault task count must be a whole number, got {n!r}")
    return Fault(uav=uav, after_tasks=int(n) if n else 2)


def parse_server_kill(text: str, pause_s: float = 3.0) -> ServerKill:
    """``T`` -> :class:`ServerKill` (SIGKILL the server T mission seconds into the run).

    Raises:
        ValueError: when T is not a number of seconds >= 0, or the pause is negative.
    """
    at = _seconds("--kill-server", text.strip(), "T", "--kill-server T")
    if not (math.isfinite(pause_s) and pause_s >= 0.0):
        raise ValueError(f"--restart-pause must be a finite number of seconds >= 0, got {pause_s!r}")
    return ServerKill(at_s=at, pause_s=pause_s)


def parse_link_outage(text: str) -> LinkOutage:
    """``UAV@T:D`` -> :class:`LinkOutage` (cut UAV's link for D seconds, T seconds into the run).

    Raises:
        ValueError: for a missing UAV, ``@`` or ``:``, or a T or D that is not a number
            of seconds (D must be positive).
    """
    form = "--link-outage UAV@T:D, e.g. uav1@60:10"
    uav, at_sign, rest = text.partition("@")
    if not at_sign or not uav.strip():
        raise ValueError(f"--link-outage: expected UAV@T:D, got {text!r} (form: {form})")
    start, colon, duration = rest.partition(":")
    if not colon:
        raise ValueError(f"--link-outage: {text!r} has no ':D' duration (form: {form})")
    at = _seconds("--link-outage", start.strip(), "T", form)
    d = _seconds("--link-outage", duration.strip(), "D", form)
    if d <= 0.0:
        raise ValueError(f"--link-outage: D must be more than 0 s, got {duration!r} (form: {form})")
    return LinkOutage(uav=uav.strip(), at_s=at, duration_s=d)


def parse_missions(text: str) -> tuple[str, ...]:
    """``mapping,mapping,delivery`` -> the scenario mission ids to run in that order.

    Raises:
        ValueError: for an empty list or an empty item (``mapping,,delivery``).
    """
    items = tuple(s.strip() for s in text.split(","))
    if not text.strip() or any(not s for s in items):
        raise ValueError(f"--missions: expected mission ids separated by commas (mapping,delivery), got {text!r}")
    return items


@dataclass(frozen=True)
class GraphEditStep:
    """Before mission ``before_mission`` (its index in the sequence, >= 1), edit the waypoint graph.

    The edit adds a waypoint halfway along the graph's longest edge through
    ``POST /api/scenario/nodes``, the REST call any editing client makes, validated by
    the server exactly like a file load. It is not saved to the scenario file, so a
    server restarted after it plans on the file's graph again.
    """

    before_mission: int
