"""What the onboard loop sends up besides the phases' own messages: telemetry, health, LiDAR
sweeps (the map's and the search's input) and depth-camera points (the search's only)."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from agents.autopilot import Telemetry
from agents.loop.state import Phase
from coopsar import protocol as P
from coopsar.depthcloud import depth_points

if TYPE_CHECKING:
    from agents.loop.onboard import OnboardLoop


class Reports:
    """Rate-limits and sends the loop's reports to the ground station."""

    def __init__(self, loop: OnboardLoop) -> None:
        self.loop = loop
        self._next_telemetry_t = 0.0
        self._next_scan_t = 0.0
        self._next_depth_t = 0.0
        c = loop.cfg
        self._depth = dataclasses.replace(c.depth_stream, hfov_deg=c.depth_hfov_deg, vfov_deg=c.depth_vfov_deg)
        self._health_sent: tuple[int, int, int, bool] = (0, 0, 0, False)
        self._next_health_t = 0.0

    def send(self, tel: Telemetry) -> None:
        """Telemetry at ``telemetry_hz``, health when a counter grew, a LiDAR sweep at ``scan_hz``,
        depth-camera points at ``depth_stream.rate_hz``."""
        lp = self.loop
        t = lp.now
        e = lp.est
        if t >= self._next_telemetry_t:
            self._next_telemetry_t = t + 1.0 / lp.cfg.telemetry_hz
            battery = min(1.0, max(0.0, tel.battery_remaining / 100.0)) if tel.battery_remaining >= 0 else 1.0
            v = tel.velocity if np.all(np.isfinite(tel.velocity)) else np.zeros(3)
            lp.link.send_telemetry(
                P.Telemetry(
                    t=float(t),
                    position=tuple(float(x) for x in e.position),
                    velocity=tuple(float(x) for x in v),
                    yaw=e.yaw,
                    battery=battery,
                    mode=tel.mode[:32],
                    armed=tel.armed,
                    landed=lp.phase in (Phase.GROUND, Phase.LANDED),
                    node=lp.node,
                )
            )
        self.maybe_health(t)
        f = lp.frame
        if f.cloud is not None and len(f.cloud) and t >= self._next_scan_t and lp.phase != Phase.GROUND:
            self._next_scan_t = t + 1.0 / lp.cfg.scan_hz
            pts = f.cloud
            if len(pts) > lp.cfg.scan_max_points:
                step = math.ceil(len(pts) / lp.cfg.scan_max_points)
                pts = pts[::step]
            pts = np.asarray(pts, dtype=np.float32) + np.asarray(lp.cfg.lidar_offset, dtype=np.float32)
            lp.link.send_scan(pts, self.odometry_pose(), f.t)
        self.maybe_depth(t)

    def maybe_depth(self, t: float) -> None:
        """Send the forward depth image's points (:func:`coopsar.depthcloud.depth_points`) when due.

        They go as :data:`~coopsar.protocol.SENSOR_DEPTH` frames through the same buffer,
        ``seq`` space and acknowledgement as the LiDAR sweeps. Not on the ground (the pad
        and the floor under it are all the camera sees there), and an image with nothing
        within range sends nothing.
        """
        lp = self.loop
        rate = self._depth.rate_hz
        if rate <= 0.0 or t < self._next_depth_t or lp.phase == Phase.GROUND:
            return
        self._next_depth_t = t + 1.0 / rate
        pts = depth_points(lp.frame.depth, self._depth)
        if len(pts):
            lp.link.send_scan(pts, self.odometry_pose(), lp.frame.t, P.SENSOR_DEPTH)

    def maybe_health(self, t: float, force: bool = False) -> None:
        """Send the health counters when one grew (at most every ``health_min_s``, unless ``force``)."""
        lp = self.loop
        counts = (
            lp.ticks.alarms,
            int(getattr(lp.link.stats, "scans_dropped", 0)),
            lp.failsafe.autopilot_losses,
            lp.failsafe.autopilot_lost,
            lp.failsafe.offboard_losses,
        )
        if counts == self._health_sent or (t < self._next_health_t and not force):
            return
        self._health_sent, self._next_health_t = counts, t + lp.cfg.health_min_s
        lp.link.send(
            P.Health(
                t=float(t),
                tick_overruns=counts[0],
                tick_max_ms=round(lp.ticks.max_s * 1e3, 1),
                scans_dropped=counts[1],
                autopilot_losses=counts[2],
                autopilot_lost=counts[3],
                offboard_losses=counts[4],
            )
        )

    def odometry_pose(self) -> tuple[float, float, float, float]:
        """The pose in the odometry frame the map expects: origin and heading at the take-off pose."""
        lp = self.loop
        d = lp.est.position - lp.home
        c, s = math.cos(-lp.odom_yaw0), math.sin(-lp.odom_yaw0)
        yaw = math.atan2(math.sin(lp.est.yaw - lp.odom_yaw0), math.cos(lp.est.yaw - lp.odom_yaw0))
        return (float(c * d[0] - s * d[1]), float(s * d[0] + c * d[1]), float(d[2]), yaw)
