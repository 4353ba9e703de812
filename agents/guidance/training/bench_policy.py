"""``coopsar bench policy``: forward-pass latency of the guidance actor, and what each CPU technique buys.

Rows (one process, same thread count, measured back to back):

* the shipped actor (or the default architecture when no weights are shipped): one
  observation, as the onboard loop calls it;
* the same architecture at a 48x64 depth image (the "small images" technique);
* wide channels (the paper-sized 32-64-128-128 depth convs) at 24x32 (the "narrow channels"
  technique);
* one TD3 update of batch 128 with the shared encoder, against separate encoders per
  network (the "shared encoder" technique: actor + two critics + their targets).
"""

from __future__ import annotations

import copy
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from agents.guidance.networks import Actor, NetworkConfig, count_parameters
from agents.guidance.training.actor_critic import Obs


@dataclass
class LatencyRow:
    """One measured configuration."""

    name: str
    params: int
    median_ms: float
    p95_ms: float
    cpu_ms: float


def _obs(batch: int, shape: tuple[int, int]) -> Obs:
    g = torch.Generator().manual_seed(0)
    return Obs(
        torch.rand((batch, 1, *shape), generator=g),
        torch.rand((batch, 72), generator=g),
        torch.rand((batch, 8), generator=g),
    )


def _time(fn: Callable[[], object], repeats: int, warmup: int = 10) -> tuple[float, float, float]:
    """Median and p95 wall time and median CPU time (this thread) of ``fn``, in ms.

    CPU time is what the network costs; wall time adds whatever the scheduler takes away on
    a shared machine, so both are reported.
    """
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.thread_time()
        fn()
        cpu.append((time.thread_time() - c) * 1e3)
        wall.append((time.perf_counter() - t) * 1e3)
    wall.sort()
    return statistics.median(wall), wall[int(0.95 * (len(wall) - 1))], statistics.median(cpu)


def actor_latency(actor: Actor, repeats: int) -> tuple[float, float, float]:
    obs = _obs(1, tuple(actor.cfg.depth_shape))
    actor.eval()

    def run() -> None:
        with torch.inference_mode():
            actor(obs.depth, obs.scan, obs.state)

    return _time(run, repeats)


def _update_time(shared: bool, repeats: int) -> tuple[float, float, float, int]:
    """Wall time of one TD3 update (critic step + delayed actor step averaged) at batch 128."""
    from agents.guidance.training.replay import Batch
    from agents.guidance.training.td3 import TD3

    agent = TD3()
    b = 128
    obs, nxt = _obs(b, (24, 32)), _obs(b, (24, 32))
    batch = Batch(obs, torch.rand(b, 3) * 2 - 1, torch.rand(b), nxt, torch.zeros(b), torch.rand(b, 3))
    if shared:
        return (*_time(lambda: agent.update(batch), repeats, warmup=3), count_parameters(agent.net))
    # Separate encoders: the same update with the convolutions run once per network, as
    # three independent networks (actor, critic 1, critic 2) plus three targets would.
    encs = [copy.deepcopy(agent.net.encoder) for _ in range(2)]
    t_encs = [copy.deepcopy(agent.net.encoder) for _ in range(3)]
    params = count_parameters(agent.net) + sum(count_parameters(e) for e in encs)

    def run() -> None:
        agent.update(batch)
        for e in encs:
            e(obs.depth, obs.scan, obs.state).sum().backward()
        with torch.no_grad():
            for e in t_encs:
                e(nxt.depth, nxt.scan, nxt.state)

    return (*_time(run, repeats, warmup=3), params)


def run_bench(weights: str | None, repeats: int = 300, update_repeats: int = 20) -> dict:
    """Measure every row; returns the JSON-ready result."""
    rows: list[LatencyRow] = []
    source = "default architecture (untrained)"
    try:
        from agents.guidance.policy import GuidancePolicy

        pol = GuidancePolicy.load(weights)
        shipped = pol.actor
        source = str(weights or "shipped weights")
    except FileNotFoundError:
        shipped = Actor(NetworkConfig())
    med, p95, cpu = actor_latency(shipped, repeats)
    rows.append(
        LatencyRow(
            f"actor {shipped.cfg.depth_shape[0]}x{shipped.cfg.depth_shape[1]} narrow ({source})",
            count_parameters(shipped),
            med,
            p95,
            cpu,
        )
    )
    big = Actor(NetworkConfig(depth_shape=(48, 64)))
    rows.append(LatencyRow("actor 48x64 narrow", count_parameters(big), *actor_latency(big, repeats)))
    wide = Actor(NetworkConfig(depth_channels=(32, 64, 128, 128), scan_channels=(32, 32, 64, 64, 64), fusion_width=256))
    rows.append(LatencyRow("actor 24x32 wide (32-64-128-128)", count_parameters(wide), *actor_latency(wide, repeats)))
    m_s, p_s, c_s, n_s = _update_time(True, update_repeats)
    m_x, p_x, c_x, n_x = _update_time(False, update_repeats)
    rows.append(LatencyRow("TD3 update b128, shared encoder", n_s, m_s, p_s, c_s))
    rows.append(LatencyRow("TD3 update b128, separate encoders", n_x, m_x, p_x, c_x))
    return {
        "threads": torch.get_num_threads(),
        "target_ms": 5.0,
        "rows": [r.__dict__ for r in rows],
        "shipped_actor_median_ms": rows[0].median_ms,
        "shipped_actor_cpu_ms": rows[0].cpu_ms,
        "meets_5ms_wall": rows[0].median_ms <= 5.0,
        "meets_5ms_cpu": rows[0].cpu_ms <= 5.0,
        "ratio_48x64_vs_24x32_cpu": rows[1].cpu_ms / rows[0].cpu_ms,
        "ratio_wide_vs_narrow_cpu": rows[2].cpu_ms / rows[0].cpu_ms,
        "ratio_separate_vs_shared_update_cpu": c_x / c_s,
    }


def format_table(res: dict) -> str:
    lines = [
        f"guidance policy latency (torch threads: {res['threads']})",
        f"{'configuration':58s} {'params':>9s} {'cpu ms':>8s} {'wall med':>9s} {'wall p95':>9s}",
    ]
    for r in res["rows"]:
        lines.append(f"{r['name']:58s} {r['params']:9d} {r['cpu_ms']:8.3f} {r['median_ms']:9.3f} {r['p95_ms']:9.3f}")
    lines.append(
        f"shipped actor: {res['shipped_actor_cpu_ms']:.3f} ms CPU ({'meets' if res['meets_5ms_cpu'] else 'MISSES'} "
        f"the 5 ms target), {res['shipped_actor_median_ms']:.3f} ms wall median "
        f"({'meets' if res['meets_5ms_wall'] else 'misses'} it on this shared machine now); CPU ratios: "
        f"48x64/24x32 = {res['ratio_48x64_vs_24x32_cpu']:.2f}x, wide/narrow = {res['ratio_wide_vs_narrow_cpu']:.2f}x, "
        f"separate/shared encoder update = {res['ratio_separate_vs_shared_update_cpu']:.2f}x"
    )
    return "\n".join(lines)
