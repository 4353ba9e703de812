"""The onboard loop: sensors -> altitude filter -> guidance policy -> safety layer -> MAVLink setpoint.

One :class:`OnboardLoop` flies one UAV for as many missions as the ground station gives it.
Each tick (``rate_hz``, 15 Hz by default, in vehicle time) it:

1. reads the newest sensor frame and estimates the pose: x, y and yaw from LiDAR-SLAM, z
   from the altitude filter (SLAM's z drifts, the paper's lesson), and feeds that pose back
   to the autopilot as a vision estimate;
2. handles the ground station's messages strictly in the order they came;
3. runs the current phase (on the ground, taking off, following a path, hovering, landing,
   landed for a delivery) and streams the resulting velocity setpoint;
4. sends telemetry and LiDAR sweeps for the map.

Path following: the policy steers towards the current node; nodes are reported
``reached`` one by one; at the goal the assignment's ``on_arrival`` runs (request the next
task, land for a delivery, hover and send ``ready`` for a synchronised landing, or land and
finish). ``hold`` hovers until ``resume``; ``land`` lands now (and takes off again after its
``duration_s``); ``abort`` hovers and lands.

Missions in sequence: the first assignment of a new mission (another ``mission_id``) starts
a fresh mission onboard: the altitude filter forgets the levels of the last one (keeping
the floor the UAV stands on), and the stall and blocked-edge bookkeeping (keyed on
assignment ids, which every mission numbers from 1) is cleared. While the UAV stands on
the ground the altitude filter is pinned to the floor (:meth:`AltitudeFilter.rest`):
coasting on the IMU there for the minutes between two missions drifted it by metres.

Blocked edges (:mod:`agents.blocked`): flying one edge without progress for
``blocked.after_s`` reports it (:class:`coopsar.protocol.Blocked`) and hovers for the
server's re-plan. Onboard health counters (tick overruns, scans dropped) go to the server
in a ``health`` message whenever one grows.

Link-loss failsafe (like PX4's data-link loss): when the ground link drops the UAV hovers
where it is; if the link stays down ``link_loss_timeout_s`` it flies back along the nodes it
came through and lands at home (``link_loss_action="rtl"``) or lands where it is
(``"land"``). A link that returns before the timeout resumes the interrupted phase.

Layout: :mod:`agents.loop.onboard` is the dispatcher (:class:`OnboardLoop`: estimate, watch,
messages, the current phase, reports); :mod:`agents.loop.phases` holds one module per phase
behind one interface (:class:`~agents.loop.phases.PhaseBehaviour`: ``tick(tel, t)``, plus
each phase's entry method); :mod:`agents.loop.failsafe` the link-loss and autopilot-loss
failsafe beside them; :mod:`agents.loop.messages` the ground station's messages and
:mod:`agents.loop.reports` telemetry, health and sweeps;
:mod:`agents.loop.config`, :mod:`agents.loop.events`, :mod:`agents.loop.ticks` and
:mod:`agents.loop.state` the settings, the event log, the tick statistics and the shared
state types.
"""

from agents.loop.config import LoopConfig
from agents.loop.events import EventLog
from agents.loop.onboard import OnboardLoop
from agents.loop.state import AltitudeEstimator, Estimate, Phase, Policy
from agents.loop.ticks import TickStats

__all__ = ["AltitudeEstimator", "Estimate", "EventLog", "LoopConfig", "OnboardLoop", "Phase", "Policy", "TickStats"]
