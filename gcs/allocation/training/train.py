"""The shipped training recipe of the GAT allocator, top to bottom.

``coopsar train allocation`` runs :func:`train` with a :class:`TrainConfig` (its defaults
are the recipe of the shipped ``weights/gat.pt``), then :func:`export` writes the weights
file the server loads. Two phases, by wall clock, in one loop:

1. **Imitation with DAgger** (``imitation_minutes``). A planning teacher
   (:class:`~gcs.allocation.training.teacher.PlanTeacher`: exact search for small two-UAV
   problems, else the auction's plan polished by local search) labels decision epochs of
   missions (:func:`~gcs.allocation.training.imitation.collect`): first missions flown by
   the teacher with injected mistakes, after ``dagger_after_minutes`` also missions flown
   by the student's own greedy decisions (DAgger), so the data covers the states the
   student's mistakes reach. Each round also labels ``first_extra`` more first epochs,
   where every UAV is placed at once and most of the greedy makespan is lost. Loss: the
   cross-entropy of each asking UAV's softmax to the teacher's task. Adam, learning rate
   cosine from ``lr_imitation`` to ``lr_min``.
2. **REINFORCE** (the rest), from the best imitation weights, with a shared per-instance
   baseline (POMO): ``samples`` rollouts per instance in the batched simulator
   :func:`~gcs.allocation.decoding.run_batch`, advantage = cost minus the mean cost of
   the same instance's rollouts, cost = makespan + ``total_weight`` x total distance.
   With ``rl_baseline = "starts"`` (the default since issue 24) the rollouts of an instance
   are POMO's multi-start ones: each starts from another forced first task of UAV 0 (the
   starts of :func:`~gcs.allocation.decoding.multi_start`, the decoding the benchmark's
   ``gat-ms`` row uses) and samples the rest; ``"samples"`` is the earlier recipe (all
   rollouts from the same state). The missions fly with BatchNorm in eval mode: in
   training mode each decision epoch would be its own BatchNorm batch and drift the
   running statistics toward end-of-mission graphs, so the greedy policy that is scored
   would not be the one the gradient saw.

   **Rollouts on Ray.** The REINFORCE rollouts are flown by ``ray_workers`` Ray actors
   (:class:`RolloutWorker`; default one per core of the local machine, which
   ``ray.init`` starts; ``ray_address`` joins a running cluster instead). At each update
   the learner, one process holding the network and the Adam state, sends the weights;
   every worker flies its own batch of instances, computes the POMO loss and its gradient
   there, and returns it; the learner averages the gradients and steps (so an update sees
   ``ray_workers`` batches). The workers return gradients, not trajectories, because the
   policy-gradient loss needs the log-probabilities of the decoded actions: recomputing
   them on a CPU-only learner would repeat the rollouts' forward passes in one process.
   The learner therefore runs on the CPU (its work is an average and an Adam step); a
   GPU learner would have to recompute those log-probabilities, which is not built.
   ``ray_workers = 1`` flies in the learner's process, without Ray.

Every ``eval_every_s`` the network is scored on a fixed validation set (greedy makespan
over the bundle auction's) and the best weights are kept; checkpoints every minute make a
run resumable. Instances are random sub-instances (2-5 UAVs, ``min_tasks``-50 tasks) of a
pool of generated halls with seeds from
:data:`~gcs.allocation.training.groups.TRAIN_SEED_BASE`, disjoint from the benchmark's.

What was tried beside this recipe and dropped (TD3, rollout and self-imitation
fine-tuning, exact-regret soft labels, a weight moving average, feature sets 1 and 3,
wider heads) is recorded, with commands and figures, in ``gcs/allocation/weights/README.md``.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from coopsar.threads import use_threads
from gcs.allocation.auction import AuctionAllocator
from gcs.allocation.decoding import BatchResult, run_batch
from gcs.allocation.features import FEATURE_SET, instance_scale
from gcs.allocation.instance import AllocationInstance, generated
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.training.groups import TRAIN_SEED_BASE
from gcs.allocation.training.imitation import Sample, collect, first_epoch, imitation_loss, stack, student_of
from gcs.allocation.training.rollout import rollout
from gcs.allocation.training.teacher import PlanTeacher

ARCH = {"features": FEATURE_SET, "head_dim": 16}
"""The network's architecture record, stored with the weights (``GATAllocatorNet(**arch)``)."""


# ----------------------------------------------------------------------------- config


@dataclass
class TrainConfig:
    """Every option of the recipe; the defaults are the shipped weights' run.

    Attributes:
        run_dir: checkpoints, log and the best weights go here (its parent holds the
            cached pool and validation set).
        minutes: wall-clock budget for the whole run (both phases).
        imitation_minutes: length of the imitation (DAgger) phase.
        pool_sizes: (UAVs, tasks, count) of the generated pool scenarios.
        min_uavs: smallest UAV count drawn.
        max_uavs: largest UAV count drawn.
        min_tasks: smallest task count drawn (6, below the benchmark's 10-task floor, so
            that missions like the 8-task demo are in range).
        max_tasks: largest task count drawn.
        small_max_tasks: most batches draw at most this many tasks (cost grows ~M^3).
        large_share: share of batches drawn up to ``max_tasks``.
        samples: REINFORCE rollouts per instance for the shared baseline.
        collect_every: imitation steps between two rounds of data collection.
        collect_missions: missions flown and labelled per collection round.
        first_extra: extra first decision epochs labelled per round (other instances of
            the same batch; one teacher plan each).
        noise: probability that an asking UAV deviates from the teacher in teacher-flown
            missions.
        dagger_after_minutes: student-flown missions start after this many minutes.
        dagger_share: share of the missions flown by the student after that.
        dagger_beta: per-epoch probability of flying the teacher's decision in those.
        dagger_noise: injected-mistake probability in student-flown missions.
        bc_batch: imitation minibatch (decision epochs of one size).
        max_samples_per_size: imitation samples kept per (UAVs, tasks) size (newest).
        episode_budget: instances per batch x tasks ~ this (keeps batch cost even).
        lr_imitation: Adam learning rate at the start of the imitation phase.
        lr_min: learning rate at its end (cosine schedule by elapsed time).
        lr_rl: Adam learning rate of the REINFORCE phase.
        total_weight: weight of the total distance in the REINFORCE cost.
        entropy_weight: entropy bonus of the REINFORCE loss.
        eval_every_s: validation period.
        val_spec: (UAVs, tasks, count) of the validation instances.
        threads: torch intra-op threads.
        seed: random seed.
        rl_baseline: ``"starts"`` (POMO multi-start rollouts, a forced first task each)
            or ``"samples"`` (all rollouts from the same first state).
        ray_workers: REINFORCE rollout workers (Ray actors, one core each); 0: every core
            of this machine (or of the cluster at ``ray_address``); 1: in this process,
            without Ray.
        ray_address: a running Ray cluster to join (``ray start --head`` prints it);
            ``None`` starts a local one.
        max_updates: stop after this many updates in all (``None``: the time budget only).
    """

    run_dir: str = "runs/allocation/gat"
    minutes: float = 58.0
    imitation_minutes: float = 38.0
    pool_sizes: tuple[tuple[int, int, int], ...] = ((2, 12, 40), (3, 22, 40), (4, 34, 30), (5, 50, 30))
    min_uavs: int = 2
    max_uavs: int = 5
    min_tasks: int = 6
    max_tasks: int = 50
    small_max_tasks: int = 30
    large_share: float = 0.3
    samples: int = 8
    collect_every: int = 4
    collect_missions: int = 2
    first_extra: int = 5
    noise: float = 0.15
    dagger_after_minutes: float = 2.0
    dagger_share: float = 0.5
    dagger_beta: float = 0.3
    dagger_noise: float = 0.05
    bc_batch: int = 64
    max_samples_per_size: int = 1500
    episode_budget: int = 160
    lr_imitation: float = 1e-3
    lr_min: float = 5e-5
    lr_rl: float = 2e-4
    total_weight: float = 0.02
    entropy_weight: float = 0.002
    eval_every_s: float = 240.0
    val_spec: tuple[tuple[int, int, int], ...] = ((2, 10, 20), (3, 20, 20), (5, 50, 12))
    threads: int = 1
    seed: int = 0
    rl_baseline: str = "starts"
    ray_workers: int = 0
    ray_address: str | None = None
    max_updates: int | None = None


# ------------------------------------------------------------------------------- data


def build_pool(cfg: TrainConfig, cache: Path) -> list[tuple[np.ndarray, int]]:
    """Generated (dist, n_uavs) pairs, cached as ``.npz`` so a resumed run skips generation."""
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return [(z[f"d{i}"], int(z[f"n{i}"])) for i in range(int(z["count"]))]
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


def draw_size(rng: np.random.Generator, cfg: TrainConfig) -> tuple[int, int]:
    """(UAVs, tasks) of a batch: most batches small (cost grows ~M^3), ``large_share`` up to
    ``max_tasks``."""
    n = int(rng.integers(cfg.min_uavs, cfg.max_uavs + 1))
    hi = cfg.max_tasks if rng.random() < cfg.large_share else min(cfg.small_max_tasks, cfg.max_tasks)
    return n, int(rng.integers(cfg.min_tasks, hi + 1))


def sample_batch(
    pool, rng: np.random.Generator, cfg: TrainConfig, size: tuple[int, int] | None = None
) -> tuple[np.ndarray, int, int]:
    """``(I, P, P)`` scaled distances of ``I`` random sub-instances of one size (``size``,
    else drawn with :func:`draw_size`).

    A subset of the homes and tasks of a larger generated hall keeps the shortest-path
    costs valid.
    """
    n, m = size if size is not None else draw_size(rng, cfg)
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


# ---------------------------------------------------------------------------- scoring


def evaluate(net: GATAllocatorNet, val) -> float:
    """Mean ratio of greedy-decoded makespan to the auction's on the validation set."""
    net.eval()
    ratios = []
    with torch.no_grad():
        for d, n, ref in val:
            res = run_batch(net, torch.as_tensor(d)[None], n, sample=False)
            ratios.append(float(res.makespan[0]) / ref)
    net.train()
    return float(np.mean(ratios))


def sampled_score(net: GATAllocatorNet, val, temperature: float, samples: int = 16, seed: int = 0) -> float:
    """Mean ratio of the best of ``samples`` sampled makespans to the auction's on ``val``."""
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
    net: GATAllocatorNet, val, temperatures: tuple[float, ...] = (1.0, 0.7, 0.5, 0.35), samples: int = 16
) -> tuple[float, dict[float, float]]:
    """The sampling temperature with the best best-of-``samples`` validation score.

    Returns the chosen temperature and the score of every candidate.
    """
    scores = {t: sampled_score(net, val, t, samples) for t in temperatures}
    return min(scores, key=scores.get), scores


# ----------------------------------------------------------------------------- losses


def _cost(res: BatchResult, cfg: TrainConfig) -> torch.Tensor:
    """``(B,)`` training cost of flown missions: makespan + ``total_weight`` x total distance."""
    return res.makespan + cfg.total_weight * res.total


def pomo_starts(count: int, m: int, samples: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Forced first moves for ``count`` instances x ``samples`` rollouts: UAV 0 takes a
    different task in each rollout of an instance (drawn without replacement while there
    are enough tasks)."""
    tasks = [rng.choice(m, size=samples, replace=samples > m) for _ in range(count)]
    k = torch.as_tensor(np.concatenate(tasks), dtype=torch.long)
    return torch.zeros_like(k), k


def reinforce_loss(net: GATAllocatorNet, dist: np.ndarray, n: int, cfg: TrainConfig, rng: np.random.Generator):
    """POMO policy gradient: ``cfg.samples`` rollouts per instance (from distinct forced
    first tasks with ``rl_baseline = "starts"``), advantage = cost minus the mean cost of
    the same instance's rollouts (scaled by its makespan). The missions fly with BatchNorm
    in eval mode (training mode is restored).

    Raises:
        ValueError: for an unknown ``cfg.rl_baseline``.
    """
    m = dist.shape[1] - n
    d = torch.as_tensor(dist).repeat_interleave(cfg.samples, dim=0)
    if cfg.rl_baseline == "starts":
        forced = pomo_starts(dist.shape[0], m, cfg.samples, rng)
    elif cfg.rl_baseline == "samples":
        forced = None
    else:
        raise ValueError(f"rl_baseline {cfg.rl_baseline!r}: choose 'starts' or 'samples'")
    net.eval()
    res = run_batch(net, d, n, sample=True, forced=forced)
    net.train()
    cost = _cost(res, cfg).reshape(-1, cfg.samples)
    mk = res.makespan.reshape(-1, cfg.samples)
    adv = (cost - cost.mean(dim=1, keepdim=True)) / mk.mean(dim=1, keepdim=True).clamp(min=1e-6)
    lp = res.log_prob.reshape(-1, cfg.samples)
    loss = (adv.detach() * lp).mean() - cfg.entropy_weight * res.entropy.mean() / m
    assert res.epochs is not None
    info = {"makespan": float(mk.mean()), "entropy": float(res.entropy.detach().mean() / m)}
    return loss, info | {"env_steps": int(res.epochs.sum())}


def _collect_round(
    cfg: TrainConfig,
    pool,
    rng: np.random.Generator,
    teacher: PlanTeacher,
    student,
    dagger: bool,
    data: dict[tuple[int, int], list[Sample]],
) -> None:
    """Fly and label one round of missions of one random size into ``data``."""
    dist, n, m = sample_batch(pool, rng, cfg)
    fresh: list[Sample] = []
    for d in dist[: cfg.collect_missions]:
        if dagger and rng.random() < cfg.dagger_share:
            fresh.extend(collect(d, n, teacher, rng, cfg.dagger_noise, student, cfg.dagger_beta))
        else:
            fresh.extend(collect(d, n, teacher, rng, cfg.noise))
    extra = dist[cfg.collect_missions : cfg.collect_missions + cfg.first_extra]
    fresh.extend(first_epoch(d, n, teacher) for d in extra)
    data[(n, m)] = (data.get((n, m), []) + fresh)[-cfg.max_samples_per_size :]


def _imitation_step(cfg: TrainConfig, net: GATAllocatorNet, rng: np.random.Generator, data) -> tuple:
    """Loss of one minibatch of one size, drawn in proportion to the samples held."""
    keys = list(data)
    weights = np.array([len(data[k]) for k in keys], dtype=float)
    key = keys[int(rng.choice(len(keys), p=weights / weights.sum()))]
    pick = rng.choice(len(data[key]), size=min(cfg.bc_batch, len(data[key])), replace=False)
    ep, labels = stack([data[key][int(i)] for i in pick])
    loss, agree = imitation_loss(net, ep, labels)
    return loss, {"imitation": float(loss.detach()), "agree": agree}, key


# -------------------------------------------------------------------- rollout workers


class RolloutWorker:
    """Flies REINFORCE batches and returns the POMO loss's gradient (a Ray actor, or in process).

    Args:
        cfg: the run's config (its sampling options).
        pool: the instance pool (:func:`build_pool`), sent once.
    """

    def __init__(self, cfg: TrainConfig, pool) -> None:
        use_threads(cfg.threads, numba=False)
        self.cfg, self.pool = cfg, pool
        self.net = GATAllocatorNet(**ARCH)

    def grads(
        self, weights: dict, seed: int, size: tuple[int, int] | None = None
    ) -> tuple[list[np.ndarray], dict, tuple[int, int]]:
        """Gradient of one batch's loss at ``weights``, its info and its (UAVs, tasks)."""
        self.net.load_state_dict(weights)
        rng = np.random.default_rng(seed)
        dist, n, m = sample_batch(self.pool, rng, self.cfg, size)
        loss, info = reinforce_loss(self.net, dist, n, self.cfg, rng)
        self.net.zero_grad()
        loss.backward()
        grads = [
            p.grad.numpy().copy() if p.grad is not None else np.zeros(p.shape, np.float32)
            for p in self.net.parameters()
        ]
        return grads, info, (n, m)


class Rollouts:
    """The learner's handle on its rollout workers: Ray actors, or one in-process worker.

    Args:
        cfg: ``ray_workers`` and ``ray_address`` pick the workers.
        pool: the instance pool.

    Raises:
        RuntimeError: when the Ray cluster has no CPU for a worker.
    """

    def __init__(self, cfg: TrainConfig, pool) -> None:
        self.started_ray, self.cfg = False, cfg
        workers = cfg.ray_workers
        if workers == 1:
            self.local: RolloutWorker | None = RolloutWorker(cfg, pool)
            self.actors: list = []
            self.workers = 1
            return
        import ray

        self.local = None
        if not ray.is_initialized():
            if cfg.ray_address:
                ray.init(address=cfg.ray_address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False)
            self.started_ray = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.workers = workers or cpus
        if cpus < 1:
            raise RuntimeError(f"Ray cluster at {cfg.ray_address or 'local'} has no CPU for a rollout worker")
        actor = ray.remote(num_cpus=1)(RolloutWorker)
        pool_ref = ray.put(pool)
        self.actors = [actor.remote(cfg, pool_ref) for _ in range(self.workers)]

    def grads(self, weights: dict, seed: int) -> list[tuple[list[np.ndarray], dict, tuple[int, int]]]:
        """Every worker's gradient at ``weights``: one batch size for all (drawn from
        ``seed``, so that no worker waits on a larger batch), each worker its own
        instances (drawn with ``seed * 1000 + i``)."""
        if self.local is not None:
            return [self.local.grads(weights, seed)]
        import ray

        size = draw_size(np.random.default_rng(seed), self.cfg)
        ref = ray.put(weights)
        return ray.get([a.grads.remote(ref, seed * 1000 + i, size) for i, a in enumerate(self.actors)])

    def close(self) -> None:
        """Stop the actors, and the local Ray instance when this handle started it."""
        if self.local is not None:
            return
        import ray

        for a in self.actors:
            ray.kill(a)
        if self.started_ray:
            ray.shutdown()


def rl_update(net: GATAllocatorNet, opt: torch.optim.Optimizer, rollouts: Rollouts, seed: int) -> tuple[dict, tuple]:
    """One REINFORCE update from the workers' averaged gradients; returns the mean info."""
    weights = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    results = rollouts.grads(weights, seed)
    for i, p in enumerate(net.parameters()):
        p.grad = torch.as_tensor(np.mean([r[0][i] for r in results], axis=0))
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()
    info = {k: float(np.mean([r[1][k] for r in results])) for k in results[0][1]}
    info["env_steps"] = int(sum(r[1]["env_steps"] for r in results))
    return info, results[0][2]


# ------------------------------------------------------------------------ checkpoints


def _validate_and_keep(net: GATAllocatorNet, val, state: dict, path: Path, cfg: TrainConfig) -> tuple[float, bool]:
    """Score the network on ``val``; save it to ``path`` when it beats ``state["best"]``."""
    score = evaluate(net, val)
    if score >= state["best"]:
        return score, False
    state["best"] = score
    torch.save({"net": net.state_dict(), "arch": ARCH, "config": asdict(cfg), "val_ratio_to_auction": score}, path)
    return score, True


def _save_ckpt(path: Path, net: GATAllocatorNet, opt: torch.optim.Optimizer, state: dict) -> None:
    torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "state": state}, path)


# ------------------------------------------------------------------------------ train


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) training; returns the path of the best weights."""
    use_threads(cfg.threads, numba=False)
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    log = (run / "log.jsonl").open("a")
    ckpt_path, best_path = run / "ckpt.pt", run / "best.pt"

    # network, optimiser, and the run's state (restored from the checkpoint when resuming)
    net = GATAllocatorNet(**ARCH)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr_imitation)
    state = {"elapsed": 0.0, "it": 0, "best": float("inf"), "phase": "imitation"}
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, weights_only=False, map_location="cpu")
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        state = ck["state"]
        print(f"resumed at {state['elapsed'] / 60:.1f} min, iteration {state['it']}", flush=True)

    # instances, the labeller, and the imitation buffer (rebuilt on resume)
    pool = build_pool(cfg, run.parent / "pool.npz")
    val = validation_set(run.parent / validation_cache_name(cfg.val_spec), cfg.val_spec)
    rng = np.random.default_rng(cfg.seed + state["it"])
    teacher = PlanTeacher()
    student = student_of(net)
    data: dict[tuple[int, int], list[Sample]] = {}
    rollouts: Rollouts | None = None

    start = time.time() - state["elapsed"]
    cpu_base, cpu0 = state.get("cpu_s", 0.0), time.process_time()
    last_ckpt = last_eval = time.time()
    if state["it"] == 0:
        last_eval = 0.0
    net.train()
    while time.time() - start < cfg.minutes * 60 and (cfg.max_updates is None or state["it"] < cfg.max_updates):
        elapsed = time.time() - start
        if state["phase"] == "imitation" and elapsed >= cfg.imitation_minutes * 60:
            # phase 2 starts from the best imitation weights, with a fresh optimiser
            state["phase"] = "rl"
            if best_path.exists():
                net.load_state_dict(torch.load(best_path, weights_only=False)["net"])
            opt = torch.optim.Adam(net.parameters(), lr=cfg.lr_rl)

        if state["phase"] == "imitation":
            frac = min(elapsed / max(cfg.imitation_minutes * 60, 1.0), 1.0)
            for group in opt.param_groups:
                group["lr"] = cfg.lr_min + 0.5 * (cfg.lr_imitation - cfg.lr_min) * (1 + math.cos(math.pi * frac))
            if not data or state["it"] % cfg.collect_every == 0:
                dagger = elapsed > cfg.dagger_after_minutes * 60
                _collect_round(cfg, pool, rng, teacher, student, dagger, data)
            loss, info, (n, m) = _imitation_step(cfg, net, rng, data)
            info |= {"samples": sum(len(v) for v in data.values()), "lr": opt.param_groups[0]["lr"]}
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
        else:
            # the rollouts fly in the workers (Ray), the learner averages their gradients
            if rollouts is None:
                rollouts = Rollouts(cfg, pool)
            opt.zero_grad()
            info, (n, m) = rl_update(net, opt, rollouts, cfg.seed * 1_000_003 + state["it"])
            state["env_steps"] = state.get("env_steps", 0) + info["env_steps"]
        state["it"] += 1

        now = time.time()
        if now - last_eval > cfg.eval_every_s:
            score, kept = _validate_and_keep(net, val, state, best_path, cfg)
            last_eval = now
            print(
                f"[{(now - start) / 60:5.1f} min, cpu {(cpu_base + time.process_time() - cpu0) / 60:5.1f} min]"
                f" it {state['it']} {state['phase']} val/auction net {score:.4f}" + (" * (net)" if kept else ""),
                flush=True,
            )
            log.write(json.dumps({"t": now - start, "it": state["it"], "phase": state["phase"], "val": score}) + "\n")
        if now - last_ckpt > 60:
            state["elapsed"] = now - start
            state["cpu_s"] = cpu_base + time.process_time() - cpu0
            _save_ckpt(ckpt_path, net, opt, state)
            last_ckpt = now
        if state["it"] % 20 == 0:
            log.write(json.dumps({"t": now - start, "it": state["it"], "n": n, "m": m, **info}) + "\n")
            log.flush()

    if rollouts is not None:
        rollouts.close()
    state["elapsed"] = time.time() - start
    state["cpu_s"] = cpu_base + time.process_time() - cpu0
    _validate_and_keep(net, val, state, best_path, cfg)
    _save_ckpt(ckpt_path, net, opt, state)
    print(
        f"done: best val/auction {state['best']:.4f}; training loop {state['elapsed'] / 60:.1f} min wall,"
        f" {state['cpu_s'] / 60:.1f} min CPU (user+sys of this process, all resumes)",
        flush=True,
    )
    return best_path


# ----------------------------------------------------------------------------- export


def export(best: Path, out: Path, run_dir: Path, temperatures: tuple[float, ...] = ()) -> float:
    """Write the weights file the server loads (``GATAllocator.load``) from ``best``.

    With ``temperatures``, the best-of-16 sampling temperature is chosen on the run's
    validation set (its ``val_spec``, cached beside ``run_dir``) and stored as
    ``sample_temperature``; else 1.

    Returns:
        the stored sampling temperature.
    """
    blob = torch.load(best, weights_only=False)
    temperature = 1.0
    if temperatures:
        recorded = (blob.get("config") or {}).get("val_spec") or TrainConfig().val_spec
        spec = tuple(tuple(int(v) for v in row) for row in recorded)
        val = validation_set(run_dir.parent / validation_cache_name(spec), spec)
        net = GATAllocatorNet(**blob.get("arch", ARCH))
        net.load_state_dict(blob["net"])
        temperature, scores = choose_temperature(net, val, temperatures)
        txt = ", ".join(f"T={t:g}: {v:.4f}" for t, v in scores.items())
        print(f"best-of-16 validation (ratio to auction): {txt}; sampling at T={temperature:g}")
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "net": blob["net"],
            "arch": blob.get("arch", ARCH),
            "sample_temperature": temperature,
            "config": blob.get("config"),
            "val_ratio_to_auction": blob.get("val_ratio_to_auction"),
        },
        out,
    )
    return temperature


if __name__ == "__main__":
    import sys

    train(TrainConfig(**json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}))
