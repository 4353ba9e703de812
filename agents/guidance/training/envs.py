"""The training env mix: several :class:`sim.envs.BatchedGuidanceEnv` stepped as one batch.

Groups (``num_envs`` copies each, one numba call per sensor per group):

* ``path-A``, ``path-B``: the training course's two goal sequences (alternated in the
  paper; here flown side by side, so every update sees both);
* ``random``: random reachable start/goal pairs in the training course's arena;
* ``gen-K``: random start/goal pairs in procedurally generated halls (generalisation);
* ``FAMILY:SEED``: graph walks (:class:`sim.envs.GraphWalk`) in generated buildings of the
  families (:mod:`coopsar.families`), one copy each; only *train*-split seeds are accepted.

The validation course's geometry and the families' validation seeds are never trained on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.guidance.training.courses import Course, generated_course, load_course

Obs = dict[str, NDArray[np.float32]]

FAMILY_WALK_GOALS = 4
"""Graph-walk goals per episode in a family building."""
FAMILY_LEG_STEPS = 200
"""Steps (0.1 s) allowed per walk goal in a family building (legs reach about 12 m)."""


@dataclass
class StepResult:
    """One batched step over all groups (next_obs is the true successor, before any autoreset)."""

    obs: Obs
    reward: NDArray[np.float64]
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]
    next_obs: Obs
    reached: NDArray[np.bool_]
    collided: NDArray[np.bool_]
    ref_action: NDArray[np.float32]


def _cat(parts: list[Obs]) -> Obs:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


class EnvMix:
    """Groups of batched envs presented as one batch of ``num_envs``."""

    def __init__(
        self,
        reward: str,
        envs_per_group: int = 8,
        depth_shape: tuple[int, int] = (24, 32),
        generated_seeds: tuple[int, ...] = (101, 102),
        course: Course | None = None,
        family_buildings: tuple[tuple[str, int], ...] = (),
    ) -> None:
        from coopsar.families import generate_building, split_of
        from sim.envs import BatchedGuidanceEnv, GoalSequence, GraphWalk, GuidanceEnvConfig, RandomGoals

        for family, seed in family_buildings:
            if split_of(family, seed) != "train":
                raise ValueError(f"{family}:{seed} is a validation building; the training mix takes train seeds only")
        course = course or load_course("training")
        groups: list[tuple[str, object]] = []
        for name, legs in course.paths.items():
            seq = GoalSequence(start=legs[0].start, goals=tuple(leg.goal for leg in legs), start_yaw=None)
            cfg = GuidanceEnvConfig(
                scenario=course.scenario, depth_shape=depth_shape, horizon=80 * len(legs), reward=reward, goals=seq
            )
            groups.append((f"path-{name}", BatchedGuidanceEnv(envs_per_group, cfg)))
        rnd = RandomGoals(min_distance=1.0, max_distance=6.0, goal_height=(0.7, 1.7), pool_size=2048)
        cfg = GuidanceEnvConfig(
            scenario=course.scenario, depth_shape=depth_shape, horizon=150, reward=reward, goals=rnd
        )
        groups.append(("random", BatchedGuidanceEnv(envs_per_group, cfg)))
        per_gen = max(1, envs_per_group // max(1, len(generated_seeds)))
        for s in generated_seeds:
            gc = generated_course(s)
            cfg = GuidanceEnvConfig(
                scenario=gc.scenario, depth_shape=depth_shape, horizon=150, reward=reward, goals=rnd
            )
            groups.append((f"gen-{s}", BatchedGuidanceEnv(per_gen, cfg)))
        walk = GraphWalk(n_goals=FAMILY_WALK_GOALS)
        for family, seed in family_buildings:
            cfg = GuidanceEnvConfig(
                scenario=generate_building(family, seed).scenario,
                depth_shape=depth_shape,
                horizon=FAMILY_LEG_STEPS * FAMILY_WALK_GOALS,
                reward=reward,
                goals=walk,
            )
            groups.append((f"{family}:{seed}", BatchedGuidanceEnv(1, cfg)))
        self.groups = groups
        self.sizes = [env.num_envs for _, env in groups]  # type: ignore[attr-defined]
        self.num_envs = int(sum(self.sizes))
        self._ref: NDArray[np.float32] = np.zeros((self.num_envs, 3), np.float32)

    def reset(self, seed: int) -> tuple[Obs, NDArray[np.float32]]:
        """Reset all envs; returns the observations and the APF reference action at them."""
        parts, refs = [], []
        for g, (_, env) in enumerate(self.groups):
            o, info = env.reset(seed=seed * 1000 + 100 * g)  # type: ignore[attr-defined]
            parts.append(o)
            refs.append(info["ref_action"])
        self._ref = np.concatenate(refs).astype(np.float32)
        return _cat(parts), self._ref

    def step(self, actions: NDArray[np.float64]) -> StepResult:
        """Step every group; ``ref_action`` is ``a*`` at the returned (post-reset) observations."""
        i = 0
        obs_p, nxt_p, rew, term, trunc, reached, collided, refs = [], [], [], [], [], [], [], []
        for (_, env), n in zip(self.groups, self.sizes, strict=True):
            o, r, te, tr, info = env.step(actions[i : i + n])  # type: ignore[attr-defined]
            i += n
            nxt = {k: v.copy() for k, v in o.items()}
            if "_final_obs" in info:
                for j in np.flatnonzero(info["_final_obs"]):
                    for k in nxt:
                        nxt[k][j] = info["final_obs"][j][k]
            obs_p.append(o)
            nxt_p.append(nxt)
            rew.append(r)
            term.append(te)
            trunc.append(tr)
            reached.append(info["reached"])
            collided.append(info["collided"])
            refs.append(info["ref_action"])
        self._ref = np.concatenate(refs).astype(np.float32)
        return StepResult(
            obs=_cat(obs_p),
            reward=np.concatenate(rew),
            terminated=np.concatenate(term),
            truncated=np.concatenate(trunc),
            next_obs=_cat(nxt_p),
            reached=np.concatenate(reached),
            collided=np.concatenate(collided),
            ref_action=self._ref,
        )

    def close(self) -> None:
        for _, env in self.groups:
            env.close()  # type: ignore[attr-defined]
