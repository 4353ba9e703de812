"""The loop's depth stream (:meth:`agents.loop.reports.Reports.maybe_depth`): depth-camera points
at their own rate, marked ``SENSOR_DEPTH``, through the link's one scan buffer and seq space."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from agents.link import GcsLink, LinkConfig
from agents.loop import LoopConfig, Phase
from agents.loop.reports import Reports
from coopsar import protocol as P
from coopsar.depthcloud import DepthPointsConfig, depth_points


def _loop(link: GcsLink, cfg: LoopConfig, depth: np.ndarray) -> SimpleNamespace:
    frame = SimpleNamespace(t=0.0, depth=depth, cloud=None)
    est = SimpleNamespace(position=np.array([2.0, 1.0, 1.0]), yaw=0.3)
    return SimpleNamespace(cfg=cfg, link=link, frame=frame, phase=Phase.FLY, est=est, home=np.zeros(3), odom_yaw0=0.0)


def _frames(link: GcsLink) -> list[P.ScanFrame]:
    return [P.decode_scan(p.data) for _, p in sorted(link._pending.items())]


def test_depth_frames_go_at_their_rate_marked_and_in_the_one_seq_space() -> None:
    link = GcsLink(LinkConfig(url="ws://127.0.0.1:9/ws/uav", uav_id="uav1", token="t"))  # never started
    cfg = LoopConfig(uav_id="uav1")
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:10] = np.inf  # nothing in range up there
    lp = _loop(link, cfg, depth)
    r = Reports(lp)  # type: ignore[arg-type]
    link.send_scan(np.ones((5, 3), np.float32), (0.0, 0.0, 1.0, 0.0), 0.0)  # a LiDAR sweep first
    for t in np.arange(0.0, 2.0, 0.1):  # 2 s of loop ticks at 10 Hz
        lp.frame.t = float(t)
        r.maybe_depth(float(t))
    frames = _frames(link)
    s0 = frames[0].seq  # the link's first seq (it starts from the clock, not 0)
    assert [f.seq - s0 for f in frames] == list(range(5))  # one seq space: LiDAR first, then depth
    assert [f.sensor for f in frames] == [P.SENSOR_LIDAR] + [P.SENSOR_DEPTH] * 4  # 2 Hz over 2 s
    assert [f.stamp for f in frames[1:]] == [0.0, 0.5, 1.0, 1.5]
    np.testing.assert_array_equal(frames[1].points, depth_points(depth, DepthPointsConfig()))
    np.testing.assert_allclose(frames[1].pose, r.odometry_pose(), atol=1e-6)  # float32 on the wire
    assert len(frames[1].points) == 38 * 64
    lp.phase = Phase.GROUND  # on the pad nothing is sent
    r.maybe_depth(10.0)
    lp.phase, lp.frame.depth = Phase.FLY, np.full((48, 64), np.inf, np.float32)  # nothing in range
    r.maybe_depth(20.0)
    assert len(_frames(link)) == 5


def test_depth_stream_off_and_the_cameras_field_of_view() -> None:
    link = GcsLink(LinkConfig(url="ws://127.0.0.1:9/ws/uav", uav_id="uav1", token="t"))
    off = LoopConfig(uav_id="uav1", depth_stream=DepthPointsConfig(rate_hz=0.0))
    r = Reports(_loop(link, off, np.full((48, 64), 2.0, np.float32)))  # type: ignore[arg-type]
    r.maybe_depth(1.0)
    assert link.pending_scans == 0
    narrow = dataclasses.replace(off, depth_stream=DepthPointsConfig(), depth_hfov_deg=60.0)
    r = Reports(_loop(link, narrow, np.full((48, 64), 2.0, np.float32)))  # type: ignore[arg-type]
    r.maybe_depth(1.0)
    (f,) = _frames(link)
    assert np.abs(f.points[:, 1]).max() < 2.0 * np.tan(np.radians(30.0))  # the loop's own field of view
