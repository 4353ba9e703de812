"""TD3 for the GAT allocator, as the paper trains it (the comparison scheme).

The actor is :class:`~gcs.allocation.model.GATAllocatorNet`'s masked per-UAV softmax; its
probability rows are the continuous action the critics see. Exploration executes a task
sampled from those rows (decoded in UAV order without duplicates, as everywhere else).
The twin critics share the encoder and take the action concatenated before their final
layers; targets use clipped double-Q and target-policy smoothing (Gaussian noise on the
target actor's logits), and the actor is updated every ``policy_delay`` critic steps by
maximising ``Q1(s, pi(s))``. Rewards come from :class:`~gcs.allocation.env.AllocationEnv`
(``r = dC - lambda_d dD - lambda_c C``).
"""

from __future__ import annotations

import copy
import json
import random
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from coopsar.threads import use_threads
from gcs.allocation.env import AllocationEnv, EnvConfig
from gcs.allocation.instance import AllocationInstance


@dataclass
class TD3Config:
    """TD3 options.

    Attributes:
        run_dir: checkpoints and log.
        minutes: wall-clock budget.
        envs: missions stepped together (one batched forward per epoch).
        buffer: replay capacity (transitions).
        batch: minibatch size.
        gamma: discount.
        tau: Polyak factor of the target networks.
        policy_delay: critic steps per actor step.
        smoothing_sigma: std of the target-policy smoothing noise (on logits).
        smoothing_clip: clip of that noise.
        lr: Adam learning rate (actor and critics).
        updates_per_epoch: gradient steps per environment epoch.
        lambda_d: reward weight of the extra distance (per scaled unit).
        eval_every_s: validation period.
        threads: torch threads.
        seed: random seed.
        features: feature-set version of the network (as the default scheme's).
    """

    run_dir: str = "runs/allocation/td3"
    minutes: float = 15.0
    envs: int = 8
    buffer: int = 50_000
    batch: int = 32
    gamma: float = 0.95
    tau: float = 0.005
    policy_delay: int = 2
    smoothing_sigma: float = 0.2
    smoothing_clip: float = 0.5
    lr: float = 3e-4
    updates_per_epoch: int = 1
    lambda_d: float = 0.5
    eval_every_s: float = 480.0
    threads: int = 1
    seed: int = 0
    features: int = 2


def _stack(states, scale):
    """One EpochBatch from several same-size states."""
    import torch

    from gcs.allocation.features import EpochBatch, from_state

    eps = [from_state(s, sc) for s, sc in zip(states, scale, strict=True)]
    return EpochBatch(
        *(torch.cat([getattr(e, f) for e in eps]) for f in ("dist", "visited", "held", "needs", "travelled"))
    )


def _decode(logits, needs, rng: np.random.Generator, explore: bool):
    """One-hot ``(B, N, M+1)`` actions decoded in UAV order without duplicates."""
    import torch

    from gcs.allocation.model import NEG

    b, n, k = logits.shape
    out = torch.zeros(b, n, k)
    probs = torch.softmax(logits, dim=-1).numpy()
    for i in range(b):
        taken = np.zeros(k, dtype=bool)
        assigned = False
        for u in range(n):
            if not needs[i, u]:
                continue
            p = probs[i, u].copy()
            p[taken] = 0.0
            stall = needs[i].all() and not assigned and not needs[i, u + 1 :].any()
            if stall and p[1:].sum() > 0:
                p[0] = 0.0
            if logits[i, u, 1:].max() <= NEG / 2 or p.sum() <= 0:
                p = np.zeros(k)
                p[0] = 1.0
            p /= p.sum()
            c = int(rng.choice(k, p=p)) if explore else int(np.argmax(p))
            if c > 0:
                taken[c] = True
                assigned = True
            out[i, u, c] = 1.0
    return out


def _best_blob(net, cfg: TD3Config, score: float) -> dict:
    """The actor's weights (critics dropped) in the allocator's weights format."""
    actor = {k: v for k, v in net.state_dict().items() if not k.startswith("q_heads")}
    return {"net": actor, "arch": {"features": cfg.features}, "config": asdict(cfg), "val_ratio_to_auction": score}


def train_td3(cfg: TD3Config) -> Path:
    """Train with TD3; returns the path of the best weights (by validation)."""
    import torch

    from gcs.allocation.features import instance_scale
    from gcs.allocation.model import GATAllocatorNet
    from gcs.allocation.train import (
        TrainConfig,
        build_pool,
        evaluate,
        sample_batch,
        validation_cache_name,
        validation_set,
    )

    use_threads(cfg.threads, numba=False)
    rng = np.random.default_rng(cfg.seed)
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    log = (run / "log.jsonl").open("a")
    net = GATAllocatorNet(critics=True, features=cfg.features)
    target = copy.deepcopy(net)
    actor_params = [p for n_, p in net.named_parameters() if not n_.startswith("q_heads")]
    opt_actor = torch.optim.Adam(actor_params, lr=cfg.lr)
    opt_critic = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    tcfg = TrainConfig()
    pool = build_pool(tcfg, run.parent / "pool.npz")
    val = validation_set(run.parent / validation_cache_name(tcfg.val_spec), tcfg.val_spec)
    buffers: dict[tuple[int, int], list] = defaultdict(list)
    start = last_eval = time.time()
    best = float("inf")
    steps = 0
    env_cfg = EnvConfig(lambda_d=cfg.lambda_d, lambda_c=1.0)
    while time.time() - start < cfg.minutes * 60:
        dist, n, m = sample_batch(pool, rng, tcfg)
        dist = dist[: cfg.envs]
        envs = [AllocationEnv(AllocationInstance(d.astype(np.float64), n), env_cfg) for d in dist]
        states = [e.reset() for e in envs]
        scales = [instance_scale(e.instance.dist, n) for e in envs]
        live = [True] * len(envs)
        while any(live):
            idx = [i for i, ok in enumerate(live) if ok]
            ep = _stack([states[i] for i in idx], [scales[i] for i in idx])
            net.eval()
            with torch.no_grad():
                logits = net.logits(ep)
            net.train()
            action = _decode(logits, ep.needs.numpy(), rng, explore=True)
            for j, i in enumerate(idx):
                a = action[j].argmax(dim=-1).numpy() - 1
                a = np.where(ep.needs[j].numpy(), a, -1)
                nxt, r, done, _ = envs[i].step(a)
                buffers[(n, m)].append((states[i], scales[i], action[j], r, nxt, done))
                states[i] = nxt
                live[i] = not done
            key = (n, m)
            if len(buffers[key]) > cfg.buffer // 8:
                buffers[key] = buffers[key][-cfg.buffer // 8 :]
            for _ in range(cfg.updates_per_epoch):
                steps += 1
                keys = [k for k, v in buffers.items() if len(v) >= cfg.batch]
                if not keys:
                    break
                sample = random.sample(buffers[random.choice(keys)], cfg.batch)
                s = _stack([t[0] for t in sample], [t[1] for t in sample])
                s2 = _stack([t[4] for t in sample], [t[1] for t in sample])
                a = torch.stack([t[2] for t in sample])
                r = torch.tensor([t[3] for t in sample], dtype=torch.float32)
                d = torch.tensor([float(t[5]) for t in sample])
                with torch.no_grad():
                    lg2 = target.logits(s2)
                    noise = (torch.randn_like(lg2) * cfg.smoothing_sigma).clamp(-cfg.smoothing_clip, cfg.smoothing_clip)
                    a2 = torch.softmax(lg2 + noise, dim=-1)
                    q1t, q2t = target.q_values(s2, a2)
                    y = r + cfg.gamma * (1 - d) * torch.minimum(q1t, q2t)
                q1, q2 = net.q_values(s, a)
                critic_loss = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
                opt_critic.zero_grad()
                critic_loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
                opt_critic.step()
                if steps % cfg.policy_delay == 0:
                    pi = torch.softmax(net.logits(s), dim=-1)
                    actor_loss = -net.q_values(s, pi)[0].mean()
                    opt_actor.zero_grad()
                    actor_loss.backward()
                    torch.nn.utils.clip_grad_norm_(actor_params, 1.0)
                    opt_actor.step()
                    with torch.no_grad():
                        for p, pt in zip(net.parameters(), target.parameters(), strict=True):
                            pt.mul_(1 - cfg.tau).add_(cfg.tau * p)
        if time.time() - last_eval > cfg.eval_every_s:
            score = evaluate(net, val)
            last_eval = time.time()
            if score < best:
                best = score
                torch.save(
                    _best_blob(net, cfg, score),
                    run / "best.pt",
                )
            print(f"[{(time.time() - start) / 60:5.1f} min] step {steps} val/auction {score:.4f}", flush=True)
            log.write(json.dumps({"t": time.time() - start, "steps": steps, "val": score}) + "\n")
            log.flush()
    score = evaluate(net, val)
    if score < best:
        torch.save(
            _best_blob(net, cfg, score),
            run / "best.pt",
        )
        best = score
    print(f"done: best val/auction {best:.4f}", flush=True)
    return run / "best.pt"


if __name__ == "__main__":
    import sys

    train_td3(TD3Config(**json.loads(sys.argv[1]) if len(sys.argv) > 1 else {}))
