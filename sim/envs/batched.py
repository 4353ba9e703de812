"""``BatchedGuidanceEnv``: N guidance envs stepped together in one process.

A native :class:`gymnasium.vector.VectorEnv`: the N vehicles live in one
:class:`sim.dynamics.Quadrotor`, and the depth camera and planar scan render all N in one
numba call each, so a step has no Python loop per env. Each copy is the same episode as
:class:`sim.envs.single.GuidanceEnv`; copy ``i`` reset with seed ``s`` equals a single env
reset with seed ``s + i`` (the convention of gymnasium's ``SyncVectorEnv``).

Observation, action and reward are exactly :mod:`coopsar.guidance_io` and
:mod:`coopsar.apf`: the observation dict holds ``depth`` ``(N, 1, H, W)``, ``scan``
``(N, 72)`` and ``state`` ``(N, 8)`` float32; the action is ``[v_x, omega, v_z]`` in
``[-1, 1]^3`` scaled by ``guidance_io.scale_action`` and flown as a body-frame velocity
command (no lateral velocity); the reward is ``apf_reward(action, ref)`` with ``ref`` the
APF reference action at the observation the action answered (``reward="apf"``) or
``distance_reward`` of the 3-D goal distance (``reward="distance"``), then
``terminal_reward`` (+2 goal, -2 collision). An episode terminates on a collision or on
reaching its last goal, and truncates at ``horizon`` steps.

``info`` (arrays over envs, each with gymnasium's ``_key`` mask): ``ref_action`` ``(N, 3)``
(the APF reference action at the returned observation, for behaviour cloning),
``reached`` (a goal was reached this step), ``collided``, ``distance_to_goal`` (3-D, m, to
the current goal), ``goal_index`` and ``goals_total``.

Autoreset (``autoreset_mode``, gymnasium 1.x :class:`AutoresetMode`):

* ``SAME_STEP`` (default): an env that ends is reset inside the same ``step``; the returned
  observation is the new episode's first, and ``info["final_obs"]`` (object array, the
  ended env's last observation dict at its index), ``info["final_info"]`` and their masks
  ``_final_obs``/``_final_info`` carry the end, as ``SyncVectorEnv`` does. Off-policy
  learners store ``final_obs`` as the transition's next observation. For a reset env,
  ``reached``/``collided`` describe the step that ended the episode, while
  ``ref_action``, ``distance_to_goal``, ``goal_index`` and ``goals_total`` describe the
  returned (new) observation; ``final_info`` holds the ended step's values of all keys.
* ``NEXT_STEP``: the step after an env ended resets it (its action is ignored; reward 0,
  not terminated).
* ``DISABLED``: the caller resets ended envs with ``reset(options={"reset_mask": mask})``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from coopsar.apf import apf_reward, distance_reward, reference_action, terminal_reward
from coopsar.guidance_io import (
    SCAN_SECTORS,
    STATE_DIM,
    heading_error,
    normalise_scan,
    scale_action,
    state_vector,
)
from coopsar.scenario import Scenario, load_scenario, shipped_scenario
from sim.dynamics import Quadrotor, QuadrotorParams
from sim.envs.config import GuidanceEnvConfig
from sim.envs.goals import Episode, GoalSampler
from sim.scene import SimScene
from sim.sensors.depth import DepthCamera, DepthCameraParams
from sim.sensors.scan import PlanarScanner, PlanarScanParams

F64 = NDArray[np.float64]


def resolve_scenario(scenario: str | Scenario) -> Scenario:
    """A :class:`Scenario` from itself, a shipped name or a file path."""
    if isinstance(scenario, Scenario):
        return scenario
    p = Path(scenario)
    if p.suffix == ".json" or p.exists():
        return load_scenario(p)
    return load_scenario(shipped_scenario(scenario))


def guidance_spaces(config: GuidanceEnvConfig) -> tuple[spaces.Dict, spaces.Box]:
    """The single-env observation and action spaces."""
    h, w = config.depth_shape
    obs = spaces.Dict(
        {
            "depth": spaces.Box(0.0, 1.0, (1, h, w), np.float32),
            "scan": spaces.Box(0.0, 1.0, (SCAN_SECTORS,), np.float32),
            "state": spaces.Box(-1.0, 1.0, (STATE_DIM,), np.float32),
        }
    )
    return obs, spaces.Box(-1.0, 1.0, (3,), np.float32)


class BatchedGuidanceEnv(VectorEnv):
    """N goal-reaching quadrotor envs in one process (see the module docstring).

    Args:
        num_envs: number of copies.
        config: episode configuration (a :class:`GuidanceEnvConfig`); keyword overrides of
            its fields may be given instead or as well (``depth_shape=(48, 64)``).
        autoreset_mode: gymnasium autoreset mode (enum or its string value).
        **overrides: fields of :class:`GuidanceEnvConfig`.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        config: GuidanceEnvConfig | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
        **overrides: Any,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        base = config or GuidanceEnvConfig()
        if overrides:
            from dataclasses import fields, replace

            known = {f.name for f in fields(GuidanceEnvConfig)}
            bad = sorted(set(overrides) - known)
            if bad:
                raise TypeError(f"unknown GuidanceEnvConfig field(s): {', '.join(bad)}")
            if "depth_shape" in overrides:
                overrides["depth_shape"] = tuple(overrides["depth_shape"])
            base = replace(base, **overrides)
        self.config = cfg = base
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.num_envs = num_envs
        self.render_mode = None
        self.scenario = resolve_scenario(cfg.scenario)
        self.scene = SimScene.from_scenario(self.scenario)
        self.single_observation_space, self.single_action_space = guidance_spaces(cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

        from dataclasses import replace as _replace

        quad: QuadrotorParams = _replace(cfg.quad, radius=cfg.uav_radius)
        self.quad = Quadrotor(num_envs, self.scene, quad)
        h, w = cfg.depth_shape
        self.camera = DepthCamera(self.scene, DepthCameraParams(width=w, height=h))
        self.scanner = PlanarScanner(
            self.scene, PlanarScanParams(rays_per_sector=cfg.scan_rays_per_sector, max_range=cfg.scan_max_range)
        )
        self.sampler = GoalSampler(self.scenario, self.scene, cfg.goals, cfg.uav_radius, cfg.spawn_height)
        a = cfg.action_scale
        self._max_step = cfg.dt * float(np.hypot(a.v_x, a.v_z))

        n = num_envs
        self._rngs: list[np.random.Generator] = [np.random.default_rng(i) for i in range(n)]
        self._keys = np.zeros(n, np.uint64)
        self._counters = np.zeros(n, np.uint64)
        self._goals: list[F64] = [np.zeros((1, 3)) for _ in range(n)]
        self._goal_idx = np.zeros(n, np.int64)
        self._goals_total = np.ones(n, np.int64)
        self._goal = np.zeros((n, 3))
        self._steps = np.zeros(n, np.int64)
        self._prev_action = np.zeros((n, 3))
        self._ref = np.zeros((n, 3))
        self._dist = np.zeros(n)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._depth_n = np.empty((n, h, w), np.float32)
        self._scan_m = np.empty((n, SCAN_SECTORS))
        self._obs: dict[str, NDArray[np.float32]] = {}

    # ----------------------------------------------------------------- gymnasium API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Reset all envs (or those in ``options["reset_mask"]``).

        Args:
            seed: an int (env ``i`` gets ``seed + i``), a list of per-env seeds, or None.
            options: ``{"reset_mask": (N,) bool}`` to reset only some envs.
        """
        super().reset(seed=None)
        n = self.num_envs
        mask = np.ones(n, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool).reshape(n)
        if seed is not None:
            seeds = [seed + i for i in range(n)] if isinstance(seed, int) else list(seed)
            if len(seeds) != n:
                raise ValueError(f"expected {n} seeds, got {len(seeds)}")
            for i, s in enumerate(seeds):
                if mask[i]:
                    self._rngs[i] = np.random.default_rng(s)
        idx = np.flatnonzero(mask)
        self._reset_envs(idx)
        self._dist = np.linalg.norm(self._goal - self.quad.pos, axis=1)
        obs = self._observe()
        return obs, self._info(np.zeros(n, bool), np.zeros(n, bool))

    def step(
        self, actions: NDArray[np.floating]
    ) -> tuple[dict[str, NDArray[np.float32]], F64, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64).reshape(n, 3)
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        a = np.clip(a, -1.0, 1.0)
        pending = self._needs_reset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        active = ~pending
        cmd_phys = scale_action(a, self.config.action_scale)
        cmd = np.zeros((n, 4))
        cmd[:, 0] = cmd_phys[:, 0]
        cmd[:, 2] = cmd_phys[:, 2]
        cmd[:, 3] = cmd_phys[:, 1]
        self.quad.step(cmd, self.config.dt, active)
        self._counters += np.uint64(1)
        self._steps += active

        pos = self.quad.pos
        dist = np.linalg.norm(self._goal - pos, axis=1)
        reached = active & (dist <= self.config.goal_tolerance)
        collided = active & self.quad.collided
        if self.config.reward == "apf":
            r = apf_reward(a, self._ref)
        else:
            r = distance_reward(self._dist, dist, self._max_step)
        r = terminal_reward(r, reached, collided)
        r = np.where(active, r, 0.0)

        last = self._goal_idx + 1 >= self._goals_total
        advance = reached & ~last & ~collided
        for i in np.flatnonzero(advance):
            self._goal_idx[i] += 1
            self._goal[i] = self._goals[i][self._goal_idx[i]]
        terminated = collided | (reached & last)
        truncated = active & ~terminated & (self._steps >= self.config.horizon)
        self._prev_action = np.where(active[:, None], a, self._prev_action)

        if pending.any():
            self._reset_envs(np.flatnonzero(pending))
        self._dist = np.linalg.norm(self._goal - self.quad.pos, axis=1)
        obs = self._observe()
        info = self._info(reached, collided)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            idx = np.flatnonzero(done)
            final_obs = np.full(n, None, dtype=object)
            final_info = np.full(n, None, dtype=object)
            for i in idx:
                final_obs[i] = {k: v[i].copy() for k, v in obs.items()}
                final_info[i] = {k: v[i] for k, v in info.items() if not k.startswith("_")}
            self._reset_envs(idx)
            self._dist = np.linalg.norm(self._goal - self.quad.pos, axis=1)
            obs = self._observe()
            fresh = self._info(np.zeros(n, bool), np.zeros(n, bool))
            for k in ("ref_action", "distance_to_goal", "goal_index", "goals_total"):
                info[k][idx] = fresh[k][idx]
            info["final_obs"] = final_obs
            info["_final_obs"] = done.copy()
            info["final_info"] = final_info
            info["_final_info"] = done.copy()
        elif self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._needs_reset = done
        return obs, r.astype(np.float64), terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        return None

    # ----------------------------------------------------------------- internals
    def _reset_envs(self, idx: NDArray[np.int64]) -> None:
        if idx.size == 0:
            return
        starts = np.empty((idx.size, 3))
        yaws = np.empty(idx.size)
        for j, i in enumerate(idx):
            rng = self._rngs[i]
            ep: Episode = self.sampler.sample(rng)
            starts[j] = ep.start
            yaws[j] = ep.yaw
            self._goals[i] = ep.goals
            self._goals_total[i] = len(ep.goals)
            self._goal_idx[i] = 0
            self._goal[i] = ep.goals[0]
            self._keys[i] = np.uint64(rng.integers(0, 2**63 - 1))
            self._counters[i] = 0
        self.quad.reset(idx, starts, yaws, landed=False)
        self._steps[idx] = 0
        self._prev_action[idx] = 0.0
        self._needs_reset[idx] = False

    def _observe(self) -> dict[str, NDArray[np.float32]]:
        """Render sensors for all envs, build the observation and the reference action."""
        q = self.quad
        noise = self.config.sensor_noise
        keys = self._keys if noise else None
        self.camera.render(q.pos, q.yaw, keys, self._counters, out=self._depth_n, normalised=True)
        self.scanner.scan(q.pos, q.yaw, keys, self._counters, out=self._scan_m)
        floor = q.floor_z()
        depth = self._depth_n.copy()[:, None, :, :]
        scan = normalise_scan(self._scan_m)
        state = state_vector(q.pos, q.yaw, self._goal, floor, self._prev_action)
        theta = heading_error(q.pos, q.yaw, self._goal)
        self._ref = reference_action(theta, q.pos[:, 2], self._goal[:, 2], self._scan_m)
        self._obs = {"depth": depth, "scan": scan, "state": state}
        return self._obs

    def _info(self, reached: NDArray[np.bool_], collided: NDArray[np.bool_]) -> dict[str, Any]:
        n = self.num_envs
        ones = np.ones(n, dtype=bool)
        info: dict[str, Any] = {
            "ref_action": self._ref.astype(np.float32),
            "reached": reached.copy(),
            "collided": collided.copy(),
            "distance_to_goal": self._dist.copy(),
            "goal_index": self._goal_idx.copy(),
            "goals_total": self._goals_total.copy(),
        }
        for k in list(info):
            info[f"_{k}"] = ones
        return info

    # ----------------------------------------------------------------- extras for tools
    @property
    def goals(self) -> F64:
        """``(N, 3)`` current goal of each env (world frame)."""
        return self._goal.copy()

    def __repr__(self) -> str:
        h, w = self.config.depth_shape
        return f"BatchedGuidanceEnv(num_envs={self.num_envs}, scenario={self.scenario.name!r}, depth={h}x{w})"
