"""Training of the GAT allocator: DAgger warm start, then policy-gradient fine-tuning.

Default scheme (``scheme="reinforce"``):

1. Imitation of :class:`gcs.allocation.teacher.PlanTeacher` (exact search for small
   two-UAV problems, else the auction plan polished by local search) for
   ``imitation_minutes``: teacher-driven missions with injected mistakes
   (:func:`gcs.allocation.imitation.collect`) give labelled decision epochs, and the
   loss is the cross-entropy of each asking UAV's softmax to the teacher's task. This is
   the cheapest way to a sound policy on a starved CPU (the teacher plans once per
   mission plus once per injected mistake; the network runs in big batches). After
   ``dagger_after_minutes``, a share ``dagger_share`` of the missions is flown by the
   student itself (greedy decoding, the teacher's decision with probability
   ``dagger_beta`` per epoch) and labelled by the re-planning teacher (DAgger), so the
   data covers the states the student's own mistakes reach. The learning rate follows a
   cosine from ``lr_imitation`` to ``lr_min`` over the phase (by wall clock, so a
   resumed run continues the same schedule).
2. REINFORCE with a shared per-instance baseline (POMO style): ``samples`` rollouts per
   instance, advantage = cost minus the mean cost of the same instance's rollouts, cost
   = makespan + ``total_weight`` x total distance. The objective is the benchmark's
   makespan itself, which is what the targets are written in. Or, with
   ``finetune="self_imitation"``, cross-entropy to the cheapest of the policy's own
   greedy and ``si_samples`` sampled missions of each instance (replayed with
   :func:`gcs.allocation.batch_env.run_batch`'s ``forced``). Or, with
   ``finetune="rollout"``, one-step rollout improvement of the greedy policy: at one
   decision epoch of each instance's greedy mission (the first with probability
   ``rollout_first_share``, where one decision changes the most), ``rollout_candidates``
   sampled decisions are each completed greedily, and the network is trained by
   cross-entropy to make the decision whose greedy completion is cheapest (the greedy
   one included, so the label is never worse than what the policy does); a share
   ``reinforce_share`` of the iterations stays REINFORCE. Every mode flies its missions
   with BatchNorm in eval mode (``freeze_bn``).

The paper's TD3 is in :mod:`gcs.allocation.td3` (``scheme="td3"``), measured against
this one in the weights README. Instances: a pool of generated scenarios (seeds from
:data:`gcs.allocation.groups.TRAIN_SEED_BASE`, disjoint from the benchmark), from which
every batch draws random sub-instances of 2-5 UAVs and 10-50 tasks by default (a subset of the
homes and tasks of a larger generated hall keeps the shortest-path costs valid).
Checkpoints are written every minute and training resumes from them.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from coopsar.threads import use_threads
from gcs.allocation.groups import TRAIN_SEED_BASE

if TYPE_CHECKING:
    import torch


@dataclass
class TrainConfig:
    """Training options.

    Attributes:
        run_dir: checkpoints, log and the best weights go here.
        minutes: wall-clock budget for the whole run (both phases).
        imitation_minutes: DAgger phase length.
        features: feature-set version of the network (:mod:`gcs.allocation.features`).
        head_dim: width of each of the 5 attention heads of both GAT layers.
        pool_sizes: (UAVs, tasks, count) of generated pool scenarios.
        min_uavs: smallest UAV count drawn.
        max_uavs: largest UAV count drawn.
        min_tasks: smallest task count drawn (the shipped weights used 6, below the
            benchmark's 10-task floor, so that missions like the 8-task demo are in range).
        max_tasks: largest task count drawn.
        small_max_tasks: most batches draw at most this many tasks (cost grows ~M^3).
        large_share: share of batches drawn up to ``max_tasks``.
        samples: rollouts per instance for the shared baseline.
        collect_every: imitation steps between two rounds of data collection.
        collect_missions: teacher missions flown per collection round.
        first_extra: extra first decision epochs labelled per collection round (other
            instances of the same batch; one teacher plan each): the first epoch, where
            every UAV is placed at once, is where most of the makespan is lost against the
            teacher's continuation (the shipped weights used 5).
        noise: probability that an asking UAV deviates from the teacher while collecting.
        dagger_after_minutes: student-flown missions start after this many minutes.
        dagger_share: share of the missions flown by the student after that.
        dagger_beta: per-epoch probability of flying the teacher's decision in those.
        dagger_noise: injected-mistake probability in student-flown missions.
        regret_weight: weight of the expected exact regret in the imitation loss (small
            two-UAV states, :mod:`gcs.allocation.regret`); 0 keeps one-hot labels only.
        regret_temperature: temperature of the soft target ``softmax(-regret / T)``.
        bc_batch: imitation minibatch (decision epochs of one size).
        max_samples_per_size: imitation samples kept per (UAVs, tasks) size (newest).
        episode_budget: instances per batch x tasks ~ this (keeps batch cost even).
        lr_imitation: Adam learning rate at the start of the DAgger phase.
        lr_min: learning rate at the end of the DAgger phase (cosine schedule).
        lr_rl: Adam learning rate of the policy-gradient phase.
        finetune: second phase: ``"reinforce"`` (policy gradient with the shared
            baseline), ``"self_imitation"`` (cross-entropy to the best of
            ``si_samples`` sampled missions and the greedy one, per instance) or
            ``"rollout"`` (cross-entropy to the best greedily completed decision at one
            epoch, :func:`rollout_loss`).
        freeze_bn: run the second phase's missions with BatchNorm in eval mode (the
            imitation phase's statistics, as at run time). In training mode every
            decision epoch of a mission is its own BatchNorm batch and moves the running
            statistics toward end-of-mission graphs, so the greedy policy that is scored
            drifts away from the one the gradient saw; self-imitation collapsed that way.
        si_samples: sampled missions per instance in self-imitation.
        si_temperature: sampling temperature of those missions.
        rollout_candidates: sampled decisions tried at the improved epoch (rollout mode).
        rollout_first_share: probability that the improved epoch is the first one (else
            one drawn uniformly from the first half of the greedy mission's epochs).
        reinforce_share: share of the second phase's iterations that are REINFORCE steps
            in rollout mode.
        total_weight: weight of the total distance in the cost.
        entropy_weight: entropy bonus.
        ema_decay: decay of the exponential moving average of the weights (and BatchNorm
            statistics) kept beside the trained network; at every validation both are
            scored and the better is kept as the best weights. 0 (the default, the recipe
            of the shipped weights) disables it; 0.998 was measured (weights README).
        eval_every_s: validation period.
        val_spec: (UAVs, tasks, count) of the validation instances.
        threads: torch intra-op threads.
        seed: random seed.
    """

    run_dir: str = "runs/allocation/gat"
    minutes: float = 55.0
    imitation_minutes: float = 30.0
    features: int = 2
    head_dim: int = 16
    pool_sizes: tuple[tuple[int, int, int], ...] = ((2, 12, 40), (3, 22, 40), (4, 34, 30), (5, 50, 30))
    min_uavs: int = 2
    max_uavs: int = 5
    min_tasks: int = 10
    max_tasks: int = 50
    small_max_tasks: int = 30
    large_share: float = 0.3
    samples: int = 8
    collect_every: int = 4
    collect_missions: int = 2
    first_extra: int = 0
    noise: float = 0.15
    dagger_after_minutes: float = 2.0
    dagger_share: float = 0.5
    dagger_beta: float = 0.3
    dagger_noise: float = 0.05
    regret_weight: float = 0.0
    regret_temperature: float = 0.02
    bc_batch: int = 64
    max_samples_per_size: int = 1500
    episode_budget: int = 160
    lr_imitation: float = 1e-3
    lr_min: float = 5e-5
    lr_rl: float = 2e-4
    finetune: str = "reinforce"
    freeze_bn: bool = True
    si_samples: int = 16
    si_temperature: float = 1.0
    rollout_candidates: int = 16
    rollout_first_share: float = 0.7
    reinforce_share: float = 0.0
    total_weight: float = 0.02
    entropy_weight: float = 0.002
    ema_decay: float = 0.0
    eval_every_s: float = 240.0
    val_spec: tuple[tuple[int, int, int], ...] = ((2, 10, 20), (3, 20, 20), (5, 50, 12))
    threads: int = 1
    seed: int = 0
    sizes_seen: list[str] = field(default_factory=list)


def build_pool(cfg: TrainConfig, cache: Path) -> list[tuple[np.ndarray, int]]:
    """Generated (dist, n_uavs) pairs, cached as ``.npz`` so a resumed run skips generation."""
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return [(z[f"d{i}"], int(z[f"n{i}"])) for i in range(int(z["count"]))]
    from gcs.allocation.instance import generated

    pool = []
    seed = TRAIN_SEED_BASE
    for n, m, count in cfg.pool_sizes:
        for _ in range(count):
            inst = generated(seed, n, m)
            seed += 1
            pool.append((inst.dist.astype(np.float32), n))
    arrays = {f"d{i}": d for i, (d, _) in enumerate(pool)} | {f"n{i}": np.array(n) for i, (_, n) in enumerate(pool)}
    np.savez_compressed(cache, count=np.array(len(pool)), **arrays)
    return pool


def sample_batch(pool, rng: np.random.Generator, cfg: TrainConfig) -> tuple[np.ndarray, int, int]:
    """``(I, P, P)`` scaled distances of ``I`` random sub-instances of one size."""
    from gcs.allocation.features import instance_scale

    n = int(rng.integers(cfg.min_uavs, cfg.max_uavs + 1))
    hi = cfg.max_tasks if rng.random() < cfg.large_share else min(cfg.small_max_tasks, cfg.max_tasks)
    m = int(rng.integers(cfg.min_tasks, hi + 1))
    fits = [i for i, (d, nu) in enumerate(pool) if nu >= n and d.shape[0] - nu >= m]
    smallest = min(pool[i][0].shape[0] for i in fits)
    fits = [i for i in fits if pool[i][0].shape[0] <= smallest + 12] or fits
    count = max(2, cfg.episode_budget // m)
    out = []
    for i in rng.choice(fits, size=count):
        d, nu = pool[int(i)]
        us = rng.choice(nu, size=n, replace=False)
        ts = nu + rng.choice(d.shape[0] - nu, size=m, replace=False)
        idx = np.concatenate([us, ts])
        sub = d[np.ix_(idx, idx)].astype(np.float64)
        out.append(sub / instance_scale(sub, n))
    return np.stack(out).astype(np.float32), n, m


VAL_SPEC: tuple[tuple[int, int, int], ...] = ((2, 10, 6), (3, 20, 6), (5, 50, 3))
"""(UAVs, tasks, count) of the first, 15-instance validation set (``val.npz``)."""


def validation_set(
    cache: Path | None = None, spec: tuple[tuple[int, int, int], ...] = VAL_SPEC
) -> list[tuple[np.ndarray, int, float]]:
    """Fixed (scaled dist, N, auction makespan) triples for model selection (cached).

    Seeds start at ``TRAIN_SEED_BASE + 500_000`` (disjoint from the pool and the benchmark);
    a larger ``spec`` extends the same sequence of seeds.
    """
    if cache is not None and cache.exists():
        z = np.load(cache)
        return [(z[f"d{i}"], int(z[f"n{i}"]), float(z[f"a{i}"])) for i in range(int(z["count"]))]
    from gcs.allocation.auction import AuctionAllocator
    from gcs.allocation.features import instance_scale
    from gcs.allocation.instance import AllocationInstance, generated
    from gcs.allocation.rollout import rollout

    out = []
    base = TRAIN_SEED_BASE + 500_000
    sizes = [(n, m) for n, m, count in spec for _ in range(count)]
    for j, (n, m) in enumerate(sizes):
        inst = generated(base + j, n, m)
        s = instance_scale(inst.dist, n)
        scaled = AllocationInstance(inst.dist / s, n)
        out.append((scaled.dist.astype(np.float32), n, rollout(AuctionAllocator(), scaled).makespan))
    if cache is not None:
        arrays = {f"d{i}": d for i, (d, _, _) in enumerate(out)}
        arrays |= {f"n{i}": np.array(n) for i, (_, n, _) in enumerate(out)}
        arrays |= {f"a{i}": np.array(a) for i, (_, _, a) in enumerate(out)}
        np.savez(cache, count=np.array(len(out)), **arrays)
    return out


def validation_cache_name(spec: tuple[tuple[int, int, int], ...]) -> str:
    """Cache file name of a validation set (``val.npz`` for the first one)."""
    spec = tuple(tuple(int(v) for v in s) for s in spec)
    if spec == VAL_SPEC:
        return "val.npz"
    return "val_" + "_".join(f"{n}x{m}x{c}" for n, m, c in spec) + ".npz"


def evaluate(net, val) -> float:
    """Mean ratio of greedy-decoded makespan to the auction's on the validation set."""
    import torch

    from gcs.allocation.batch_env import run_batch

    net.eval()
    ratios = []
    with torch.no_grad():
        for d, n, ref in val:
            res = run_batch(net, torch.as_tensor(d)[None], n, sample=False)
            ratios.append(float(res.makespan[0]) / ref)
    net.train()
    return float(np.mean(ratios))


def sampled_score(net, val, temperature: float, samples: int = 16, seed: int = 0) -> float:
    """Mean ratio of the best of ``samples`` sampled makespans to the auction's on ``val``."""
    import torch

    from gcs.allocation.batch_env import run_batch

    net.eval()
    ratios = []
    with torch.no_grad():
        for j, (d, n, ref) in enumerate(val):
            gen = torch.Generator().manual_seed(seed + j)
            dd = torch.as_tensor(d)[None].repeat(samples, 1, 1)
            res = run_batch(net, dd, n, sample=True, generator=gen, temperature=temperature)
            ratios.append(float(res.makespan.min()) / ref)
    net.train()
    return float(np.mean(ratios))


def choose_temperature(
    net, val, temperatures: tuple[float, ...] = (1.0, 0.7, 0.5, 0.35), samples: int = 16
) -> tuple[float, dict[float, float]]:
    """The sampling temperature with the best best-of-``samples`` validation score.

    Returns the chosen temperature and the score of every candidate.
    """
    scores = {t: sampled_score(net, val, t, samples) for t in temperatures}
    return min(scores, key=scores.get), scores


def _averaged(net, decay: float):
    """An exponential moving average of ``net`` (weights and buffers), or None."""
    if decay <= 0:
        return None
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    return AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def _validate_and_keep(net, ema, val, state: dict, path: Path, arch: dict, cfg: TrainConfig):
    """Score the network (and its moving average, when kept) on ``val``; save the better
    one to ``path`` when it beats ``state["best"]``.

    Returns:
        the scores by kind (``"net"``, ``"ema"``) and the kind saved, or None.
    """
    import torch

    modules = {"net": net} | ({"ema": ema.module} if ema is not None else {})
    scores = {kind: evaluate(module, val) for kind, module in modules.items()}
    kind, score = min(scores.items(), key=lambda kv: kv[1])
    if score >= state["best"]:
        return scores, None
    state["best"] = score
    blob = {"net": modules[kind].state_dict(), "arch": arch, "config": asdict(cfg), "val_ratio_to_auction": score}
    torch.save(blob, path)
    return scores, kind


def _save_ckpt(path: Path, net, opt, ema, state: dict) -> None:
    import torch

    blob = {"net": net.state_dict(), "opt": opt.state_dict(), "state": state}
    if ema is not None:
        blob["ema"] = ema.state_dict()
    torch.save(blob, path)


def _cost(res, cfg: TrainConfig):
    """``(B,)`` training cost of flown missions: makespan + ``total_weight`` x total distance."""
    return res.makespan + cfg.total_weight * res.total


def reinforce_loss(net, dist: np.ndarray, n: int, cfg: TrainConfig):
    """POMO-style policy gradient: ``cfg.samples`` rollouts per instance, advantage =
    cost minus the mean cost of the same instance's rollouts (scaled by its makespan)."""
    import torch

    from gcs.allocation.batch_env import run_batch

    m = dist.shape[1] - n
    d = torch.as_tensor(dist).repeat_interleave(cfg.samples, dim=0)
    net.train(not cfg.freeze_bn)
    res = run_batch(net, d, n, sample=True)
    net.train()
    cost = _cost(res, cfg).reshape(-1, cfg.samples)
    mk = res.makespan.reshape(-1, cfg.samples)
    adv = (cost - cost.mean(dim=1, keepdim=True)) / mk.mean(dim=1, keepdim=True).clamp(min=1e-6)
    lp = res.log_prob.reshape(-1, cfg.samples)
    loss = (adv.detach() * lp).mean() - cfg.entropy_weight * res.entropy.mean() / m
    return loss, {"makespan": float(mk.mean()), "entropy": float(res.entropy.detach().mean() / m)}


def _decisions_of(greedy: list, sampled: list, best):
    """Per-epoch ``(I, N)`` decisions of mission ``best[i]`` of each instance ``i``, where
    mission 0 is the greedy one (``greedy``: ``(I, N)`` per epoch) and mission ``j > 0``
    the ``j``-th sample (``sampled``: ``(I * (k - 1), N)`` per epoch, instance-major).
    Missions shorter than the longest are padded with -1 (nothing forced)."""
    import torch

    i = best.shape[0]
    out = []
    for e in range(max(len(greedy), len(sampled))):
        g = greedy[e] if e < len(greedy) else torch.full_like(greedy[0], -1)
        s = sampled[e] if e < len(sampled) else torch.full_like(sampled[0], -1)
        both = torch.cat([g[:, None], s.reshape(i, -1, g.shape[1])], dim=1)
        out.append(both[torch.arange(i), best])
    return out


def self_imitation_loss(net, dist: np.ndarray, n: int, cfg: TrainConfig):
    """Cross-entropy to the best of the policy's own missions, per instance.

    Each instance is flown greedily and ``cfg.si_samples`` times sampled (no gradient,
    eval mode); the mission of lowest cost (makespan + ``total_weight`` x total) is
    replayed with its decisions forced and the network is trained to make them. The
    greedy decoding is what the benchmark scores, and the best of 16 samples is several
    points better than it, so this pulls the greedy mode toward what sampling already
    finds, with far less variance than a policy gradient.
    """
    import torch

    from gcs.allocation.batch_env import run_batch

    k = cfg.si_samples + 1
    d = torch.as_tensor(dist)
    record: list[torch.Tensor] = []
    net.eval()
    with torch.no_grad():
        greedy = run_batch(net, d, n, sample=False, record=record)
        sampled_rec: list[torch.Tensor] = []
        sampled = run_batch(
            net, d.repeat_interleave(k - 1, dim=0), n, sample=True, temperature=cfg.si_temperature, record=sampled_rec
        )
    i = d.shape[0]
    cost = torch.cat([_cost(greedy, cfg)[:, None], _cost(sampled, cfg).reshape(i, k - 1)], dim=1)
    forced = _decisions_of(record, sampled_rec, cost.argmin(dim=1))
    net.train(not cfg.freeze_bn)
    res = run_batch(net, d, n, sample=False, forced=forced)
    net.train()
    gain = 1.0 - cost.min(dim=1).values / cost[:, 0].clamp(min=1e-6)
    info = {"makespan": float(greedy.makespan.mean()), "si_gain": float(gain.mean())}
    return res.imitation, info


def rollout_label(net, dist: torch.Tensor, n: int, cfg: TrainConfig, rng: np.random.Generator):
    """The improved epoch ``t``, its label and the candidates' costs (no gradient).

    Each instance is flown greedily; at one epoch ``t`` (the first with probability
    ``cfg.rollout_first_share``, else uniform over epochs 1 to half the longest mission's
    count, where later decisions still matter) ``cfg.rollout_candidates`` copies sample
    their decision and finish greedily.

    Returns:
        ``t``; the ``(I, N)`` decisions at ``t`` of the cheapest of each instance's
        missions (in ``run_batch``'s ``record`` format), the greedy one included; and the
        ``(I, 1 + K)`` costs (makespan + ``total_weight`` x total), greedy first.
    """
    import torch

    from gcs.allocation.batch_env import run_batch

    k = cfg.rollout_candidates
    i = dist.shape[0]
    record: list[torch.Tensor] = []
    was = net.training
    net.eval()
    with torch.no_grad():
        greedy = run_batch(net, dist, n, sample=False, record=record)
        late = len(record) >= 4 and rng.random() >= cfg.rollout_first_share
        t = int(rng.integers(1, len(record) // 2 + 1)) if late else 0
        gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
        tried: list[torch.Tensor] = []
        copies = dist.repeat_interleave(k, dim=0)
        alt = run_batch(net, copies, n, sample=True, sample_epoch=t, generator=gen, record=tried)
    net.train(was)
    cost = torch.cat([_cost(greedy, cfg)[:, None], _cost(alt, cfg).reshape(i, k)], dim=1)
    label = _decisions_of(record[t : t + 1], tried[t : t + 1], cost.argmin(dim=1))[0]
    return t, label, cost


def rollout_loss(net, dist: np.ndarray, n: int, cfg: TrainConfig, rng: np.random.Generator):
    """One-step rollout improvement of the greedy policy, distilled by cross-entropy.

    The label of :func:`rollout_label` is the decision whose greedy completion is cheapest;
    the loss is the cross-entropy of the network's decision at that epoch (the greedy
    mission is replayed up to it) to that label. The benchmark scores greedy decoding, and
    this credits one decision with the outcome of the greedy policy that follows it,
    without the variance of a fully sampled mission.
    """
    import torch

    from gcs.allocation.batch_env import run_batch

    d = torch.as_tensor(dist)
    t, label, cost = rollout_label(net, d, n, cfg, rng)
    net.train(not cfg.freeze_bn)
    res = run_batch(net, d, n, sample=False, forced=[torch.full_like(label, -1)] * t + [label])
    net.train()
    gain = 1.0 - cost.min(dim=1).values / cost[:, 0].clamp(min=1e-6)
    info = {"greedy_cost": float(cost[:, 0].mean()), "rollout_gain": float(gain.mean()), "epoch": t}
    return res.imitation, info


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) training; returns the path of the best weights."""
    import torch

    from gcs.allocation.imitation import collect, first_epoch, imitation_loss, stack, student_of
    from gcs.allocation.model import GATAllocatorNet
    from gcs.allocation.teacher import PlanTeacher

    if cfg.finetune not in ("reinforce", "self_imitation", "rollout"):
        raise ValueError(f"unknown finetune {cfg.finetune!r}; choose 'reinforce', 'self_imitation' or 'rollout'")
    use_threads(cfg.threads, numba=False)
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    log = (run / "log.jsonl").open("a")
    ckpt_path, best_path = run / "ckpt.pt", run / "best.pt"
    arch = {"features": cfg.features, "head_dim": cfg.head_dim}
    net = GATAllocatorNet(**arch)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr_imitation)
    ema = _averaged(net, cfg.ema_decay)
    student = student_of(net)
    state = {"elapsed": 0.0, "it": 0, "best": float("inf"), "phase": "imitation"}
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, weights_only=False)
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        if ema is not None and "ema" in ck:
            ema.load_state_dict(ck["ema"])
        state = ck["state"]
        print(f"resumed at {state['elapsed'] / 60:.1f} min, iteration {state['it']}", flush=True)
    pool = build_pool(cfg, run.parent / "pool.npz")
    val = validation_set(run.parent / validation_cache_name(cfg.val_spec), cfg.val_spec)
    rng = np.random.default_rng(cfg.seed + state["it"])
    teacher = PlanTeacher()
    data: dict[tuple[int, int], list] = {}
    data_count: list[int] = []
    start = time.time() - state["elapsed"]
    cpu_base, cpu0 = state.get("cpu_s", 0.0), time.process_time()
    last_ckpt = last_eval = time.time()
    if state["it"] == 0:
        last_eval = 0.0
    net.train()
    while time.time() - start < cfg.minutes * 60:
        elapsed = time.time() - start
        if state["phase"] == "imitation" and elapsed > cfg.imitation_minutes * 60:
            state["phase"] = "rl"
            if best_path.exists():
                net.load_state_dict(torch.load(best_path, weights_only=False)["net"])
            opt = torch.optim.Adam(net.parameters(), lr=cfg.lr_rl)
            ema = _averaged(net, cfg.ema_decay)
        if state["phase"] == "imitation":
            frac = min(elapsed / max(cfg.imitation_minutes * 60, 1.0), 1.0)
            for group in opt.param_groups:
                group["lr"] = cfg.lr_min + 0.5 * (cfg.lr_imitation - cfg.lr_min) * (1 + math.cos(math.pi * frac))
            if len(data_count) == 0 or state["it"] % cfg.collect_every == 0:
                dist, n, m = sample_batch(pool, rng, cfg)
                dagger = elapsed > cfg.dagger_after_minutes * 60
                exact = cfg.regret_weight > 0
                fresh = []
                for d in dist[: cfg.collect_missions]:
                    if dagger and rng.random() < cfg.dagger_share:
                        got = collect(d, n, teacher, rng, cfg.dagger_noise, student, cfg.dagger_beta, regrets=exact)
                    else:
                        got = collect(d, n, teacher, rng, cfg.noise, regrets=exact)
                    fresh.extend(got)
                extra = dist[cfg.collect_missions : cfg.collect_missions + cfg.first_extra]
                fresh.extend(first_epoch(d, n, teacher, exact) for d in extra)
                data[(n, m)] = (data.get((n, m), []) + fresh)[-cfg.max_samples_per_size :]
                data_count[:] = [sum(len(v) for v in data.values())]
            keys = list(data)
            weights = np.array([len(data[k]) for k in keys], dtype=float)
            key = keys[int(rng.choice(len(keys), p=weights / weights.sum()))]
            pick = rng.choice(len(data[key]), size=min(cfg.bc_batch, len(data[key])), replace=False)
            ep, labels, regrets = stack([data[key][int(i)] for i in pick])
            loss, agree = imitation_loss(net, ep, labels, regrets, cfg.regret_temperature, cfg.regret_weight)
            n, m = key
            info = {
                "imitation": float(loss.detach()),
                "agree": agree,
                "samples": data_count[0],
                "lr": opt.param_groups[0]["lr"],
            }
        else:
            dist, n, m = sample_batch(pool, rng, cfg)
            if cfg.finetune == "rollout" and rng.random() >= cfg.reinforce_share:
                loss, info = rollout_loss(net, dist, n, cfg, rng)
            else:
                step = self_imitation_loss if cfg.finetune == "self_imitation" else reinforce_loss
                loss, info = step(net, dist, n, cfg)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        if ema is not None:
            ema.update_parameters(net)
        state["it"] += 1
        now = time.time()
        if now - last_eval > cfg.eval_every_s:
            scores, kept = _validate_and_keep(net, ema, val, state, best_path, arch, cfg)
            last_eval = now
            shown = " ".join(f"{k} {v:.4f}" for k, v in scores.items())
            print(
                f"[{(now - start) / 60:5.1f} min, cpu {(cpu_base + time.process_time() - cpu0) / 60:5.1f} min]"
                f" it {state['it']} {state['phase']} val/auction {shown}" + (f" * ({kept})" if kept else ""),
                flush=True,
            )
            row = {"t": now - start, "it": state["it"], "phase": state["phase"], "val": scores["net"]}
            log.write(json.dumps(row | ({"val_ema": scores["ema"]} if "ema" in scores else {})) + "\n")
        if now - last_ckpt > 60:
            state["elapsed"] = now - start
            state["cpu_s"] = cpu_base + time.process_time() - cpu0
            _save_ckpt(ckpt_path, net, opt, ema, state)
            last_ckpt = now
        if state["it"] % 20 == 0:
            log.write(json.dumps({"t": now - start, "it": state["it"], "n": n, "m": m, **info}) + "\n")
            log.flush()
    state["elapsed"] = time.time() - start
    state["cpu_s"] = cpu_base + time.process_time() - cpu0
    _validate_and_keep(net, ema, val, state, best_path, arch, cfg)
    _save_ckpt(ckpt_path, net, opt, ema, state)
    print(
        f"done: best val/auction {state['best']:.4f}; training loop {state['elapsed'] / 60:.1f} min wall,"
        f" {state['cpu_s'] / 60:.1f} min CPU (user+sys of this process, all resumes)",
        flush=True,
    )
    return best_path


if __name__ == "__main__":
    import sys

    train(TrainConfig(**json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}))
