"""``coopsar train guidance``: the shipped recipe, top to bottom.

1. ``bc``: DAgger behaviour cloning of the blend teacher (:func:`.teacher.blend_teacher`,
   with the swept path of ``teacher_half_width``) over the env mix, which includes
   ``family_buildings`` train-split buildings of every generator family (issue 18).
   Round 0 flies the teacher; later rounds fly a mixture of teacher and the cloned policy
   (teacher share 0.5, 0.25, ..., 0 in the last round), always labelled with the teacher's
   action at the visited observation, so the policy learns to recover from its own mistakes.
2. ``critic``: the twin critics regress the APF reward's returns of the cloned policy on
   the BC rollouts (TD3 critic steps with the actor fixed), so TD3 starts from a critic that
   already values the warm-started actor.
3. ``td3``: TD3 on the env mix (:mod:`.envs`) with the paper's APF reward; the encoder is
   frozen and the actor keeps a TD3+BC pull towards the teacher (``bc_weight``).

Every ``eval_every`` TD3 env steps (and at the end of BC and of TD3) the actor is exported
(``snapshots/actor_<steps>.pt``) and flown on the training and validation courses; the CSV
log and the learning-curve PNG are rewritten. ``checkpoint.pt`` (networks, optimisers,
counters, phase, RNG states) makes the run resumable (``--resume DIR``); the replay buffer is
not saved and refills after a resume. Model selection (:mod:`.select`) then picks the weights.

The whole run is set by one dataclass, :class:`TrainConfig`, whose defaults are the command
that produced the shipped weights (``agents/guidance/weights/README.md``). What was tried and
dropped (the paper's ``a*`` as the BC teacher, TD3 from scratch, the distance reward and the
reward bench that compared it) is recorded in that README.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from agents.guidance.networks import NetworkConfig
from agents.guidance.training.replay import ReplayBuffer, obs_to_tensors
from agents.guidance.training.td3 import TD3, TD3Config, export_actor
from agents.guidance.training.teacher import DEPTH_BAND, GAP_LOOKAHEAD, SWEPT_HALF_WIDTH, blend_teacher
from coopsar.threads import use_threads

CSV_FIELDS = (
    "env_steps",
    "phase",
    "updates",
    "wall_s",
    "episodes",
    "goals",
    "crashes",
    "mean_reward",
    "critic_loss",
    "actor_loss",
    "bc_loss",
    "train_success",
    "train_crash",
    "val_success",
    "val_crash",
    "snapshot",
)

REWARD = "apf"
"""The TD3 reward: the paper's APF reward (:mod:`sim.envs`)."""

BC_LR = 1e-3
"""Adam learning rate of the behaviour-cloning updates."""
BC_NOISE = 0.1
"""Gaussian noise on the flown actions while collecting BC data and the critic's rollouts."""


@dataclass
class TrainConfig:
    """One training run; the defaults are the shipped weights' command.

    Attributes:
        steps: TD3 env steps after the warm start.
        seed: seeds torch, numpy and the envs.
        envs_per_group: copies per env group of the course groups (5 groups: about 4.6x this many
            envs), besides one env per family building.
        dagger_rounds: behaviour-cloning rounds; bc_round_steps: env steps collected per round.
        bc_updates: BC minibatch updates per round; bc_batch: their batch size.
        critic_updates: critic pre-training updates after BC.
        updates_per_iter: TD3 updates per batched env step.
        buffer: replay capacity (transitions).
        gamma: TD3 discount per 0.1 s step (0.97: a horizon of about 3 s).
        tau: Polyak factor of the target networks.
        actor_lr, critic_lr: TD3 learning rates (the critic's also trains the encoder, until it is frozen).
        policy_noise, noise_clip: target-policy smoothing noise and its clip.
        policy_delay: critic steps per actor step.
        exploration_noise: std of the Gaussian noise on the flown actions during TD3.
        batch_size: transitions per TD3 update.
        bc_weight: TD3+BC pull of the actor towards the teacher's action during TD3 (0 = plain TD3).
        eval_every: TD3 env steps between snapshots/evaluations.
        eval_runs_val: validation-course runs per evaluation; eval_runs_train: training-course runs.
        threads: torch threads.
        family_buildings: train-split seeds per generator family in the env mix (one env of
            graph walks each, :mod:`.envs`; 0 = none).
        teacher_half_width: the blend teacher's swept-path half width, metres
            (:func:`.teacher.blend_teacher`; 0 = the whole forward half-plane).
        teacher_depth_band: the blend teacher's depth band, metres: depth points down to this
            far below the UAV are obstacles too (:func:`.teacher.depth_band_scan`; 0 = the scan only).
        teacher_gap_lookahead: the blend teacher steers for the clear heading nearest the goal's,
            clear this far ahead (:func:`.teacher.gap_heading`), metres; 0 = toward the goal.
        teacher_turn_first: the blend teacher turns before it flies on (full speed within
            30 degrees of its aim, none beyond 60), keeps clear of the floor and of overhangs,
            and takes narrow passages slowly (:func:`.teacher.narrow_speed`).
        net: network sizes (:class:`agents.guidance.networks.NetworkConfig`).
    """

    steps: int = 14_000
    seed: int = 0
    envs_per_group: int = 4
    dagger_rounds: int = 8
    bc_round_steps: int = 16_000
    bc_updates: int = 3_000
    bc_batch: int = 64
    critic_updates: int = 100
    updates_per_iter: int = 1
    buffer: int = 150_000
    gamma: float = 0.97
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    exploration_noise: float = 0.1
    batch_size: int = 128
    bc_weight: float = 1.0
    eval_every: int = 4_000
    eval_runs_val: int = 2
    eval_runs_train: int = 1
    threads: int = 1
    family_buildings: int = 12
    teacher_half_width: float = SWEPT_HALF_WIDTH
    teacher_depth_band: float = DEPTH_BAND
    teacher_gap_lookahead: float = GAP_LOOKAHEAD
    teacher_turn_first: bool = True
    net: NetworkConfig = field(default_factory=NetworkConfig)

    def td3(self) -> TD3Config:
        """The TD3 learner's settings (encoder not frozen yet: it is frozen after BC)."""
        names = {f.name for f in fields(TD3Config)} - {"freeze_encoder"}
        return TD3Config(**{n: getattr(self, n) for n in names})

    def family_mix(self) -> tuple[tuple[str, int], ...]:
        """The family buildings of the env mix: the first ``family_buildings`` train seeds of each family."""
        from coopsar.families import FAMILIES, seeds_of

        return tuple((f, s) for f in FAMILIES for s in seeds_of(f, "train", self.family_buildings))

    def teacher(self, obs: dict) -> np.ndarray:
        """The blend teacher's labels for a batch of observations, with this run's swept path."""
        return blend_teacher(
            obs,
            half_width=self.teacher_half_width,
            depth_band=self.teacher_depth_band,
            gap_lookahead=self.teacher_gap_lookahead,
            turn_first=self.teacher_turn_first,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """Read a saved config; a run made with a removed option is refused with the option named.

        Raises:
            ValueError: the run used the distance reward or another teacher than blend.
        """
        d = dict(d)
        if d.pop("reward", REWARD) != REWARD or d.pop("teacher", "blend") != "blend":
            raise ValueError(
                "this run used a removed option (a reward other than apf or a teacher other than blend); "
                "see agents/guidance/weights/README.md, 'Tried and removed'"
            )
        d.pop("warmup_steps", None)
        d.setdefault("family_buildings", 0)  # runs saved before issue 18's recipe
        d.setdefault("teacher_half_width", 0.0)
        d.setdefault("teacher_depth_band", 0.0)
        d.setdefault("teacher_gap_lookahead", 0.0)
        d.setdefault("teacher_turn_first", False)
        old_td3 = d.pop("td3", None)  # runs saved before the settings were one dataclass
        if old_td3 is not None:
            d.update({k: v for k, v in old_td3.items() if k != "freeze_encoder"})
        net = NetworkConfig.from_dict(d.pop("net"))
        return cls(**d, net=net)


class Trainer:
    """One resumable training run in ``out_dir``."""

    def __init__(self, cfg: TrainConfig, out_dir: Path, progress: bool = True) -> None:
        self.cfg = cfg
        self.out = out_dir
        self.progress = progress
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "snapshots").mkdir(exist_ok=True)
        use_threads(cfg.threads, numba=False)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.agent = TD3(cfg.net, cfg.td3())
        self.buffer = ReplayBuffer(cfg.buffer, cfg.net.depth_shape)
        self.state = {"phase": "bc", "round": 0, "env_steps": 0, "td3_steps": 0, "wall_s": 0.0, "next_eval": 0}
        self.rows: list[dict] = []
        self._t0 = time.perf_counter()
        self._ep = {"episodes": 0, "goals": 0, "crashes": 0, "reward_sum": 0.0, "reward_n": 0}
        self._losses: dict[str, list[float]] = {"critic": [], "actor": [], "bc": []}

    # ------------------------------------------------------------------ the recipe
    def run(self) -> Path:
        """Run (or continue) the three phases; returns the run directory."""
        from tqdm import tqdm

        from agents.guidance.training.envs import EnvMix

        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
        env = EnvMix(
            REWARD,
            cfg.envs_per_group,
            tuple(cfg.net.depth_shape),
            generated_seeds=(100 + cfg.seed * 2, 101 + cfg.seed * 2),
            family_buildings=cfg.family_mix(),
        )
        use_threads(cfg.threads, numba=False)
        obs, _ = env.reset(seed=cfg.seed * 7919 + self.state["env_steps"])
        n = env.num_envs
        self._bc_opt = torch.optim.Adam(self.agent.net.actor_parameters(), lr=BC_LR)
        total = cfg.dagger_rounds * cfg.bc_round_steps + cfg.steps
        bar = tqdm(
            total=total,
            initial=min(self.state["env_steps"], total),
            unit="step",
            disable=not self.progress,
            desc=f"train {REWARD}",
            mininterval=5.0,
        )

        # 1. DAgger behaviour cloning of the blend teacher.
        if self.state["phase"] == "bc":
            while self.state["round"] < cfg.dagger_rounds:
                r = self.state["round"]
                share = 1.0 if r == 0 else 0.5**r if r < cfg.dagger_rounds - 1 else 0.0
                obs = self._collect(
                    env, obs, max(1, cfg.bc_round_steps // n), teacher_share=share, noise=BC_NOISE, bar=bar
                )
                for _ in range(cfg.bc_updates):
                    self._losses["bc"].append(self._bc_update())
                self.state["round"] += 1
                self.log_row(evaluate=self.state["round"] == cfg.dagger_rounds)
            self.state["phase"] = "critic"

        # 2. Critic pre-training on the BC rollouts, the encoder frozen from here on.
        if self.state["phase"] == "critic":
            if len(self.buffer) == 0:  # resumed here: the buffer was not saved
                obs = self._collect(env, obs, max(1, cfg.bc_round_steps // n), noise=BC_NOISE, bar=bar)
            self.agent.set_freeze_encoder(True)
            self.agent.sync_target()
            for _ in range(cfg.critic_updates):
                st = self.agent.update(self.buffer.sample(cfg.batch_size, self.rng), train_actor=False)
                self._losses["critic"].append(st.critic_loss)
            self.agent.sync_target()
            self.log_row(evaluate=False)
            self.state["phase"] = "td3"

        # 3. TD3 with the APF reward and the TD3+BC pull, evaluated every eval_every steps.
        if not self.agent.cfg.freeze_encoder:
            self.agent.set_freeze_encoder(True)
        if self.state["next_eval"] <= self.state["td3_steps"]:
            self.state["next_eval"] = self.state["td3_steps"] + cfg.eval_every
        while self.state["td3_steps"] < cfg.steps:
            before = self.state["env_steps"]
            obs = self._collect(env, obs, 1, noise=cfg.exploration_noise, bar=bar)
            self.state["td3_steps"] += self.state["env_steps"] - before
            if len(self.buffer) >= cfg.batch_size:
                for _ in range(cfg.updates_per_iter):
                    st = self.agent.update(self.buffer.sample(cfg.batch_size, self.rng))
                    self._losses["critic"].append(st.critic_loss)
                    if not np.isnan(st.actor_loss):
                        self._losses["actor"].append(st.actor_loss)
            if self.state["td3_steps"] >= self.state["next_eval"]:
                self.state["next_eval"] += cfg.eval_every
                self.log_row(evaluate=True)
        if not self.rows or self.rows[-1]["env_steps"] != self.state["env_steps"] or not self.rows[-1]["snapshot"]:
            self.log_row(evaluate=True)
        bar.close()
        env.close()
        return self.out

    # ------------------------------------------------------------------ rollouts and updates
    def _collect(self, env, obs: dict, n_iters: int, teacher_share: float = 0.0, noise: float = 0.0, bar=None) -> dict:
        """Fly ``n_iters`` batched steps of the policy (a ``teacher_share`` of the envs fly the
        teacher), storing every transition labelled with the teacher's action."""
        n = env.num_envs
        for _ in range(n_iters):
            label = self.cfg.teacher(obs).astype(np.float32)
            a = self.agent.act(obs_to_tensors(obs)).numpy().astype(np.float64)
            if teacher_share > 0.0:
                use_t = self.rng.random(n) < teacher_share
                a[use_t] = label[use_t]
            if noise > 0.0:
                a = np.clip(a + noise * self.rng.standard_normal(a.shape), -1.0, 1.0)
            res = env.step(a)
            self.buffer.add(
                obs,
                a.astype(np.float32),
                res.reward.astype(np.float32),
                res.next_obs,
                res.terminated.astype(np.float32),
                label,
            )
            done = res.terminated | res.truncated
            self._ep["episodes"] += int(done.sum())
            self._ep["goals"] += int(res.reached.sum())
            self._ep["crashes"] += int(res.collided.sum())
            self._ep["reward_sum"] += float(res.reward.sum())
            self._ep["reward_n"] += n
            self.state["env_steps"] += n
            obs = res.obs
            if bar is not None:
                bar.update(n)
        return obs

    def _bc_update(self) -> float:
        net = self.agent.net
        net.encoder.train()
        net.actor.train()
        b = self.buffer.sample(self.cfg.bc_batch, self.rng)
        pred = net.act(b.obs)
        loss = ((pred - b.ref_action) ** 2).sum(-1).mean()
        self._bc_opt.zero_grad(set_to_none=True)
        loss.backward()
        self._bc_opt.step()
        return float(loss.detach())

    # ------------------------------------------------------------------ evaluation and log
    def evaluate_snapshot(self, label: str) -> dict:
        from agents.guidance.policy import GuidancePolicy
        from agents.guidance.training.courses import load_course
        from agents.guidance.training.evaluate import evaluate_course, policy_act

        path = self.out / "snapshots" / f"actor_{label}.pt"
        export_actor(
            self.agent.net,
            path,
            {"env_steps": self.state["env_steps"], "phase": self.state["phase"], "config": self.cfg.to_dict()},
        )
        pol = GuidancePolicy.load(path)
        depth = tuple(self.cfg.net.depth_shape)
        tr = None
        if self.cfg.eval_runs_train > 0:
            tr = evaluate_course(
                policy_act(pol), load_course("training"), runs=self.cfg.eval_runs_train, seed=500, depth_shape=depth
            )
        va = evaluate_course(
            policy_act(pol), load_course("validation"), runs=self.cfg.eval_runs_val, seed=900, depth_shape=depth
        )
        return {
            "train_success": tr.success if tr else float("nan"),
            "train_crash": tr.crash_rate if tr else float("nan"),
            "val_success": va.success,
            "val_crash": va.crash_rate,
            "snapshot": path.name,
        }

    def log_row(self, evaluate: bool) -> None:
        ep = self._ep
        row = {
            "env_steps": self.state["env_steps"],
            "phase": self.state["phase"],
            "updates": self.agent.updates,
            "wall_s": round(self._wall(), 1),
            "episodes": ep["episodes"],
            "goals": ep["goals"],
            "crashes": ep["crashes"],
            "mean_reward": round(ep["reward_sum"] / max(1, ep["reward_n"]), 4),
            "critic_loss": _mean(self._losses["critic"]),
            "actor_loss": _mean(self._losses["actor"]),
            "bc_loss": _mean(self._losses["bc"]),
            "train_success": "",
            "train_crash": "",
            "val_success": "",
            "val_crash": "",
            "snapshot": "",
        }
        if evaluate:
            row.update(self.evaluate_snapshot(f"{self.state['env_steps']:07d}"))
        self.rows.append(row)
        self._ep = {k: 0 if k != "reward_sum" else 0.0 for k in self._ep}
        self._losses = {k: [] for k in self._losses}
        with (self.out / "log.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            w.writeheader()
            w.writerows(self.rows)
        plot_curve(self.rows, self.out / "learning_curve.png", title=f"{REWARD} reward, seed {self.cfg.seed}")
        self.save_checkpoint()
        if self.progress and evaluate:
            print(
                f"[{row['wall_s']:7.0f}s] steps {row['env_steps']:7d} {row['phase']:6s} "
                f"val {row['val_success']:.3f} (crash {row['val_crash']:.3f}) train {row['train_success']:.3f} "
                f"reward {row['mean_reward']}",
                flush=True,
            )

    # ------------------------------------------------------------------ persistence
    def save_checkpoint(self) -> None:
        self.state["wall_s"] = self._wall()
        d = {
            "agent": self.agent.state_dict(),
            "state": self.state,
            "config": self.cfg.to_dict(),
            "torch_rng": torch.get_rng_state(),
            "np_rng": self.rng.bit_generator.state,
        }
        tmp = self.out / "checkpoint.pt.tmp"
        torch.save(d, tmp)
        tmp.replace(self.out / "checkpoint.pt")

    @classmethod
    def resume(cls, out_dir: Path, progress: bool = True, steps: int | None = None) -> Trainer:
        d = torch.load(out_dir / "checkpoint.pt", map_location="cpu", weights_only=False)
        cfg = TrainConfig.from_dict(d["config"])
        if steps is not None:
            cfg.steps = steps
        tr = cls(cfg, out_dir, progress)
        tr.agent = TD3.from_state_dict(d["agent"])
        tr.state = d["state"]
        torch.set_rng_state(d["torch_rng"])
        tr.rng.bit_generator.state = d["np_rng"]
        tr._t0 = time.perf_counter() - float(tr.state["wall_s"])
        log = out_dir / "log.csv"
        if log.exists():
            with log.open() as f:
                tr.rows = list(csv.DictReader(f))
        return tr

    def _wall(self) -> float:
        return time.perf_counter() - self._t0


def _mean(v: list[float]) -> str:
    v = [x for x in v if np.isfinite(x)]
    return f"{np.mean(v):.4f}" if v else ""


def plot_curve(rows: list[dict], path: Path, title: str) -> None:
    """Validation/training success and crash rate against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [r for r in rows if str(r.get("val_success", "")) != ""]
    fig, ax = plt.subplots(figsize=(7, 4))
    if pts:
        x = [int(r["env_steps"]) for r in pts]
        ax.plot(x, [float(r["val_success"]) for r in pts], "o-", label="validation success")
        ax.plot(x, [float(r["train_success"]) for r in pts], "s--", label="training-course success")
        ax.plot(x, [float(r["val_crash"]) for r in pts], "x:", label="validation crash rate")
    ax.axhline(0.95, color="grey", lw=0.8, ls="--")
    bc_end = [int(r["env_steps"]) for r in rows if r.get("phase") == "critic"]
    if bc_end:
        ax.axvline(bc_end[0], color="k", lw=0.8, ls=":", label="end of BC")
    ax.set_xlabel("env steps")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
