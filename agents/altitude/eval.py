"""``coopsar eval altitude``: the altitude filter against ground truth on simulated flights.

Seeded multi-level flights (:mod:`agents.altitude.flights`) are flown by the simulated
airframe; the simulator's sensor models produce what the UAV would read: LiDAR-SLAM pose
(:mod:`sim.sensors.odometry`, z drifting in the corridor), the flight controller's
vertical velocity and attitude (:mod:`sim.sensors.imu`) and the downward depth camera
(:mod:`sim.sensors.downward`) at 30 Hz. Four z sources are compared with the truth:

* raw SLAM z;
* depth only: take-off floor + the plain five-patch height, no level tracking (what a
  range finder alone gives: wrong by the platform height over the platform);
* the filter without bias estimation (first-order complementary filter);
* the filter (:class:`agents.altitude.AltitudeFilter`), fed the measured attitude.

Floor steps of at least ``min_step`` under the vehicle are the true level changes; a
detection must come within ``detect_frames`` camera frames of the step with the right
sign and size (``size_tolerance``); other detections are false.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from agents.altitude.filter import AltitudeFilter, AltitudeFilterParams
from agents.altitude.flights import FlightTruth, FollowerParams, fly, plans_for
from agents.altitude.patches import FivePatchEstimator
from coopsar.geometry import Boxes
from coopsar.scenario import Scenario
from sim.sensors.downward import DownwardCamera, DownwardCameraParams
from sim.sensors.imu import Imu, ImuParams
from sim.sensors.odometry import SlamOdometry, SlamOdometryParams, feature_poorness

F64 = NDArray[np.float64]

METHODS = ("raw SLAM z", "depth only (no level tracking)", "filter, no bias estimate", "filter")

#: Done-when targets of the issue.
TARGET_RMS = 0.03
TARGET_MAX_TRANSITION = 0.15
TARGET_MIN_DRIFT = 0.3


@dataclass(frozen=True)
class EvalConfig:
    """What to fly and how to score it.

    Attributes:
        flights: number of seeded flights.
        seed: master seed (flights, gusts and every sensor's noise derive from it).
        camera: downward camera model.
        imu: IMU model.
        slam: SLAM odometry model.
        filter: filter parameters.
        follower: waypoint follower (its ``dt`` is the camera frame period).
        min_step: floor steps at least this high must be detected, m.
        detect_frames: a detection counts within this many frames of the true step.
        size_tolerance: a detection's step size must match the truth within this, m.
        transition_window: errors within this many seconds of a true step are
            "during transitions", s.
        threads: numba threads for the sensor kernels while the eval runs. The batches are
            small (one image per flight per step), so thread hand-off costs more than it
            saves on a busy machine: 1 by default.
        generic_visits: graph nodes per flight on scenarios other than sapience.
    """

    flights: int = 20
    seed: int = 0
    camera: DownwardCameraParams = field(default_factory=DownwardCameraParams)
    imu: ImuParams = field(default_factory=ImuParams)
    slam: SlamOdometryParams = field(default_factory=SlamOdometryParams)
    filter: AltitudeFilterParams = field(default_factory=AltitudeFilterParams)
    follower: FollowerParams = field(default_factory=FollowerParams)
    min_step: float = 0.3
    detect_frames: int = 3
    size_tolerance: float = 0.1
    transition_window: float = 1.0
    threads: int = 1
    generic_visits: int = 8


@dataclass(frozen=True)
class MethodScore:
    """Error of one z source over every active sample of every flight, m."""

    method: str
    rms: float
    max: float
    max_transition: float
    worst_flight_rms: float


@dataclass(frozen=True)
class LevelScore:
    """Level-change detection against the true floor steps."""

    true_steps: int
    detected: int
    missed: int
    false: int
    latency_mean_frames: float
    latency_max_frames: int


@dataclass
class EvalResult:
    """Everything the eval measured (``to_json`` gives the ``--json`` object)."""

    scenario: str
    flights: int
    seed: int
    samples: int
    frame_rate_hz: float
    image: tuple[int, int]
    methods: list[MethodScore]
    levels: LevelScore
    slam_drift_min: float
    slam_drift_median: float
    slam_drift_max: float
    coasting_fraction: float
    longest_coast_s: float
    us_per_sample_wall: float
    us_per_sample_cpu: float
    per_flight: list[dict[str, Any]]
    series: dict[str, F64] = field(repr=False)
    eval_seconds: float = 0.0

    def method(self, name: str) -> MethodScore:
        return next(m for m in self.methods if m.method == name)

    def targets(self) -> dict[str, dict[str, Any]]:
        """The issue's done-when checks with the measured figures."""
        f = self.method("filter")
        lv = self.levels
        return {
            "slam_drift_at_least_0.3m_every_flight": {
                "value": self.slam_drift_min,
                "pass": self.slam_drift_min >= TARGET_MIN_DRIFT,
            },
            "filter_rms_at_most_0.03m": {"value": f.rms, "pass": f.rms <= TARGET_RMS},
            "filter_max_in_transitions_at_most_0.15m": {
                "value": f.max_transition,
                "pass": f.max_transition <= TARGET_MAX_TRANSITION,
            },
            "every_step_detected_within_frames": {
                "value": f"{lv.detected}/{lv.true_steps}",
                "pass": lv.missed == 0 and lv.true_steps > 0,
            },
            "no_false_level_changes": {"value": lv.false, "pass": lv.false == 0},
        }

    def to_json(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "series"}
        d["targets"] = self.targets()
        return d


def _truth_steps(truth: FlightTruth, i: int, min_step: float) -> list[tuple[int, float]]:
    """``(frame, step)`` of every floor change of at least ``min_step`` in flight ``i``."""
    f = truth.floor_z[i]
    act = truth.active[i]
    ks = np.flatnonzero((np.abs(np.diff(f)) >= min_step) & act[1:] & act[:-1]) + 1
    return [(int(k), float(f[k] - f[k - 1])) for k in ks]


def _match(
    truth_steps: list[tuple[int, float]], detections: list[tuple[int, float]], frames: int, tol: float
) -> tuple[int, int, list[int]]:
    """Greedy one-to-one matching: ``(detected, false, latencies)``."""
    used = [False] * len(detections)
    latencies: list[int] = []
    for k, step in truth_steps:
        best = None
        for j, (kd, sd) in enumerate(detections):
            if used[j] or abs(kd - k) > frames or abs(sd - step) > tol:
                continue
            if best is None or abs(kd - k) < abs(detections[best][0] - k):
                best = j
        if best is not None:
            used[best] = True
            latencies.append(detections[best][0] - k)
    return len(latencies), used.count(False), latencies


def run_eval(
    scenario: Scenario, config: EvalConfig | None = None, scenario_name: str = "", progress: bool = False
) -> EvalResult:
    """Fly ``config.flights`` seeded flights and score every z source (see the module doc).

    Args:
        scenario: the building.
        config: flights, models and scoring.
        scenario_name: the name to report (default ``scenario.name``).
        progress: show a progress bar of the sensor pass on stderr.
    """
    cfg = config or EvalConfig()
    if cfg.flights < 1:
        raise ValueError(f"flights must be >= 1, got {cfg.flights}")
    threads = numba.get_num_threads()
    numba.set_num_threads(min(cfg.threads, numba.config.NUMBA_NUM_THREADS))
    try:
        return _run(scenario, cfg, scenario_name, progress)
    finally:
        numba.set_num_threads(threads)


def _run(scenario: Scenario, cfg: EvalConfig, scenario_name: str, progress: bool) -> EvalResult:
    started = time.perf_counter()
    rng_plan, rng_fly, rng_slam, rng_imu, rng_cam = np.random.default_rng(cfg.seed).spawn(5)
    plans = plans_for(scenario, cfg.flights, rng_plan, cfg.generic_visits)
    truth = fly(scenario, plans, rng_fly, cfg.follower)
    n, steps = truth.active.shape
    dt = cfg.follower.dt
    boxes = Boxes.from_scenario(scenario)
    ground_z = float(scenario.arena.min[2])
    slam = SlamOdometry(cfg.slam, rng_slam, n)
    imu = Imu(cfg.imu, rng_imu, n)
    cam = DownwardCamera(cfg.camera)
    shape = (cfg.camera.height, cfg.camera.width)
    fp = cfg.filter
    filters = [AltitudeFilter(fp, home_floor_z=p.home_floor_z) for p in plans]
    no_bias = [
        AltitudeFilter(AltitudeFilterParams(**{**asdict(fp), "estimate_bias": False}), home_floor_z=p.home_floor_z)
        for p in plans
    ]
    plain = FivePatchEstimator(shape, fp.hfov_deg, fp.vfov_deg, fp.patch_fraction, fp.min_valid_fraction)
    z = {m: np.full((n, steps), np.nan) for m in METHODS}
    slam_xy = np.full((n, steps, 2), np.nan)
    coasting = np.zeros((n, steps), dtype=bool)
    coast_time = np.zeros((n, steps))
    detections: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    depth_only_last = np.array([p.home_floor_z for p in plans])
    wall = cpu = 0.0
    updates = 0
    frames: Any = range(steps)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="camera frames", unit="frame", mininterval=2.0)
    for k in frames:
        act = truth.active[:, k]
        idx = np.flatnonzero(act)
        if idx.size == 0:
            continue
        pos, vel, att = truth.pos[:, k], truth.vel[:, k], truth.attitude[:, k]
        est = slam.step(pos, att[:, 2], dt, feature_poorness(pos, boxes, cfg.slam, ground_z))
        reading = imu.step(vel, att, dt)
        depth = cam.render(pos[idx], att[idx, 2], boxes, rng_cam, attitude=att[idx, :2], ground_z=ground_z)
        t = float(truth.t[k])
        for j, i in enumerate(idx):
            img = depth[j]
            vz = float(reading.vz[i])
            tilt = (float(reading.attitude[i, 0]), float(reading.attitude[i, 1]))
            w0, c0 = time.perf_counter(), time.process_time()
            out = filters[i].update(img, vz, t, tilt)
            wall += time.perf_counter() - w0
            cpu += time.process_time() - c0
            updates += 1
            z["filter"][i, k] = out.z
            coasting[i, k] = out.coasting
            coast_time[i, k] = out.coast_time
            if out.level_change:
                ev = filters[i].events[-1]
                detections[i].append((k, ev.to_z - ev.from_z))
            z["filter, no bias estimate"][i, k] = no_bias[i].update(img, vz, t, tilt).z
            h = plain.measure(img).height
            if h == h:
                depth_only_last[i] = plans[i].home_floor_z + h - fp.camera_height
            z["depth only (no level tracking)"][i, k] = depth_only_last[i]
        z["raw SLAM z"][idx, k] = est.pos[idx, 2]
        slam_xy[idx, k] = est.pos[idx, :2]

    true_z = truth.pos[..., 2]
    act = truth.active
    window = np.zeros_like(act)
    w_frames = round(cfg.transition_window / dt)
    detected = false = true_steps = 0
    latencies: list[int] = []
    per_flight: list[dict[str, Any]] = []
    for i in range(n):
        ts = _truth_steps(truth, i, cfg.min_step)
        for k, _ in ts:
            window[i, max(0, k - w_frames) : k + w_frames + 1] = True
        d, f, lat = _match(ts, detections[i], cfg.detect_frames, cfg.size_tolerance)
        true_steps += len(ts)
        detected += d
        false += f
        latencies += lat
        err = np.abs(z["filter"][i] - true_z[i])[act[i]]
        per_flight.append(
            {
                "flight": i,
                "uav": plans[i].uav,
                "duration_s": float(act[i].sum() * dt),
                "slam_drift_max": float(np.nanmax(np.abs(z["raw SLAM z"][i] - true_z[i])[act[i]])),
                "filter_rms": float(np.sqrt(np.mean(err**2))),
                "filter_max": float(err.max()),
                "true_steps": len(ts),
                "detected": d,
                "false": f,
            }
        )
    window &= act
    methods = []
    for m in METHODS:
        e = z[m] - true_z
        flight_rms = [float(np.sqrt(np.mean(e[i][act[i]] ** 2))) for i in range(n)]
        methods.append(
            MethodScore(
                m,
                rms=float(np.sqrt(np.mean(e[act] ** 2))),
                max=float(np.abs(e[act]).max()),
                max_transition=float(np.abs(e[window]).max()) if window.any() else math.nan,
                worst_flight_rms=max(flight_rms),
            )
        )
    drifts = np.array([pf["slam_drift_max"] for pf in per_flight])
    series = {
        "t": truth.t,
        "true_pos": truth.pos[0],
        "active": act[0],
        "slam_xy": slam_xy[0],
        "floor_z": truth.floor_z[0],
        **{f"z:{m}": z[m][0] for m in METHODS},
        "detections": np.array([k for k, _ in detections[0]], dtype=int),
    }
    return EvalResult(
        scenario=scenario_name or scenario.name,
        flights=n,
        seed=cfg.seed,
        samples=int(act.sum()),
        frame_rate_hz=1.0 / dt,
        image=shape,
        methods=methods,
        levels=LevelScore(
            true_steps=true_steps,
            detected=detected,
            missed=true_steps - detected,
            false=false,
            latency_mean_frames=float(np.mean(latencies)) if latencies else math.nan,
            latency_max_frames=int(max((abs(v) for v in latencies), default=0)),
        ),
        slam_drift_min=float(drifts.min()),
        slam_drift_median=float(np.median(drifts)),
        slam_drift_max=float(drifts.max()),
        coasting_fraction=float(coasting[act].mean()),
        longest_coast_s=float(coast_time[act].max()),
        us_per_sample_wall=wall / max(updates, 1) * 1e6,
        us_per_sample_cpu=cpu / max(updates, 1) * 1e6,
        per_flight=per_flight,
        series=series,
        eval_seconds=time.perf_counter() - started,
    )


def format_table(r: EvalResult) -> str:
    """The human-readable report of one eval."""
    lines = [
        f"altitude eval: {r.scenario}, {r.flights} flights, seed {r.seed}, {r.samples} samples at "
        f"{r.frame_rate_hz:.0f} Hz, depth {r.image[1]}x{r.image[0]}",
        "",
        f"{'z source':<32}{'RMS [m]':>10}{'max [m]':>10}{'max in transitions [m]':>25}{'worst-flight RMS [m]':>23}",
    ]
    for m in r.methods:
        lines.append(f"{m.method:<32}{m.rms:>10.4f}{m.max:>10.4f}{m.max_transition:>25.4f}{m.worst_flight_rms:>23.4f}")
    lv = r.levels
    base = r.method("raw SLAM z").rms
    lines += [
        "",
        f"filter RMS is {r.method('filter').rms / base:.3f} x raw SLAM's "
        f"({base / max(r.method('filter').rms, 1e-12):.0f} times smaller)",
        f"level changes (floor steps >= 0.3 m): true {lv.true_steps}, detected {lv.detected}, missed {lv.missed}, "
        f"false {lv.false}; latency mean {lv.latency_mean_frames:+.2f} frames, max |{lv.latency_max_frames}| frames",
        f"raw SLAM z drift per flight (max |error|): min {r.slam_drift_min:.3f} m, median {r.slam_drift_median:.3f} m,"
        f" max {r.slam_drift_max:.3f} m",
        f"filter: {r.us_per_sample_wall:.1f} us/sample wall, {r.us_per_sample_cpu:.1f} us/sample CPU; coasting "
        f"{100 * r.coasting_fraction:.2f} % of samples, longest coast {r.longest_coast_s:.2f} s",
        "",
        "done-when targets:",
    ]
    for name, t in r.targets().items():
        v = t["value"]
        shown = f"{v:.4f}" if isinstance(v, float) else str(v)
        lines.append(f"  {'PASS' if t['pass'] else 'MISS'}  {name}: {shown}")
    lines.append(f"(eval took {r.eval_seconds:.0f} s)")
    return "\n".join(lines)


def write_figure(r: EvalResult, path: str | Path) -> Path:
    """The paper's figure for flight 0: x, y, z against time for truth, raw SLAM and corrected."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = r.series
    a = s["active"]
    t = s["t"][a]
    truth = s["true_pos"][a]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, c, name in zip(axes, range(3), "xyz", strict=True):
        ax.plot(t, truth[:, c], color="black", lw=1.6, label="ground truth")
        if c < 2:
            ax.plot(t, s["slam_xy"][a][:, c], color="tab:red", lw=1.0, ls="--", label="raw LiDAR-SLAM")
            ax.plot(t, s["slam_xy"][a][:, c], color="tab:blue", lw=0.8, alpha=0.7, label="corrected (SLAM x, y)")
        else:
            ax.plot(t, s["z:raw SLAM z"][a], color="tab:red", lw=1.0, ls="--", label="raw LiDAR-SLAM")
            ax.plot(t, s["z:depth only (no level tracking)"][a], color="tab:gray", lw=0.8, ls=":", label="depth only")
            ax.plot(t, s["z:filter"][a], color="tab:blue", lw=1.0, label="corrected (filter)")
            ax.plot(t, s["floor_z"][a], color="tab:brown", lw=0.8, alpha=0.6, label="floor under UAV")
            for k in s["detections"]:
                ax.axvline(s["t"][k], color="tab:green", lw=0.6, alpha=0.7)
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("time [s] (green: detected level changes)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[2].legend(loc="upper right", fontsize=8)
    f = r.method("filter")
    fig.suptitle(
        f"Height-corrected LiDAR-SLAM vs ground truth ({r.scenario}, flight 0 of {r.flights}, seed {r.seed}); "
        f"filter RMS {100 * f.rms:.1f} cm over all flights"
    )
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
