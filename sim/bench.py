"""``coopsar bench sim``: env-steps per second of the guidance envs on a scenario.

Cases, side by side in one run:

* (a) :class:`BatchedGuidanceEnv`, 32x24 depth + 72-sector scan, ``num_envs`` envs;
* (b) the same with 64x48 depth;
* (c) gymnasium's own :class:`gymnasium.vector.AsyncVectorEnv` over ``async_envs`` copies
  of the single :class:`GuidanceEnv` (32x24), the peer of (a); the ratio (a)/(c) is printed.

Actions are uniform random (seeded), episodes autoreset; the first steps (numba compile,
pool building) are excluded from the timing. An env-step is one step of one env.

Each case reports wall-clock env-steps/s and env-steps per CPU-second (the CPU time of
this process and, for (c), of its worker processes, read from ``/proc``). On a shared
machine the wall-clock rate falls with the load of other processes while the CPU-time
rate is what the code costs; both are printed, with the 1-minute load average.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

TARGETS = {"a": 10_000.0, "b": 5_000.0}


def _time_batched(num_envs: int, shape: tuple[int, int], steps: int, scenario: str) -> dict[str, Any]:
    from sim.envs import BatchedGuidanceEnv, GuidanceEnvConfig

    env = BatchedGuidanceEnv(num_envs, GuidanceEnvConfig(scenario=scenario, depth_shape=shape))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps + 10, num_envs, 3))
    for i in range(10):
        env.step(acts[i])
    episodes = 0
    c0 = time.process_time()
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, te, tr, _ = env.step(acts[10 + i])
        episodes += int(np.count_nonzero(te | tr))
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    env.close()
    return {
        "num_envs": num_envs,
        "depth_hw": list(shape),
        "steps": steps,
        "seconds": round(dt, 4),
        "env_steps_per_s": round(steps * num_envs / dt, 1),
        "cpu_seconds": round(cpu, 4),
        "env_steps_per_cpu_s": round(steps * num_envs / cpu, 1),
        "episodes_ended": episodes,
    }


def _make_single(scenario: str, shape: tuple[int, int]) -> Callable[[], Any]:
    def make() -> Any:
        from sim.envs import GuidanceEnv, GuidanceEnvConfig

        return GuidanceEnv(GuidanceEnvConfig(scenario=scenario, depth_shape=shape))

    return make


def _time_async(num_envs: int, shape: tuple[int, int], steps: int, scenario: str) -> dict[str, Any]:
    from gymnasium.vector import AsyncVectorEnv

    env = AsyncVectorEnv([_make_single(scenario, shape) for _ in range(num_envs)])
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps + 5, num_envs, 3)).astype(np.float32)
    for i in range(5):
        env.step(acts[i])
    pids = [p.pid for p in env.processes]
    w0 = sum(_proc_cpu(pid) for pid in pids)
    c0 = time.process_time()
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(acts[5 + i])
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0 + sum(_proc_cpu(pid) for pid in pids) - w0
    env.close()
    return {
        "num_envs": num_envs,
        "depth_hw": list(shape),
        "steps": steps,
        "seconds": round(dt, 4),
        "env_steps_per_s": round(steps * num_envs / dt, 1),
        "cpu_seconds": round(cpu, 4),
        "env_steps_per_cpu_s": round(steps * num_envs / cpu, 1) if cpu > 0 else None,
    }


def _proc_cpu(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux ``/proc``; 0 elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_bench(
    num_envs: int = 64,
    steps: int = 300,
    async_envs: int | None = None,
    async_steps: int = 60,
    scenario: str = "sapience",
    threads: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the three cases and return the figures as one JSON-able dict.

    Args:
        num_envs: envs of the batched cases.
        steps: timed steps of each batched case.
        async_envs: worker processes of the AsyncVectorEnv case (default ``num_envs``).
        async_steps: timed steps of the AsyncVectorEnv case.
        scenario: the scenario.
        threads: numba threads for the batched env (0: sequential kernels).
        progress: print a line per case to stderr.
    """
    import sys

    from sim.raycast import set_parallel

    if num_envs < 1 or steps < 1 or async_steps < 1:
        raise ValueError("envs and steps must be >= 1")
    if threads > 0:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        set_parallel(True)
    out: dict[str, Any] = {"scenario": scenario, "cpu_count": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}
    for key, shape in (("a", (24, 32)), ("b", (48, 64))):
        if progress:
            print(
                f"case ({key}): batched {num_envs} envs, depth {shape[1]}x{shape[0]} ...", file=sys.stderr, flush=True
            )
        r = _time_batched(num_envs, shape, steps, scenario)
        r["target"] = TARGETS[key]
        r["target_met"] = r["env_steps_per_s"] >= TARGETS[key]
        out[key] = r
    n_async = async_envs or num_envs
    if progress:
        print(f"case (c): AsyncVectorEnv {n_async} workers, depth 32x24 ...", file=sys.stderr, flush=True)
    out["c"] = _time_async(n_async, (24, 32), async_steps, scenario)
    out["ratio_a_over_c"] = round(out["a"]["env_steps_per_s"] / out["c"]["env_steps_per_s"], 2)
    c_cpu = out["c"]["env_steps_per_cpu_s"]
    out["ratio_a_over_c_cpu"] = round(out["a"]["env_steps_per_cpu_s"] / c_cpu, 2) if c_cpu else None
    out["load_avg_1m_after"] = os.getloadavg()[0]
    set_parallel(False)
    return out


def format_table(r: dict[str, Any]) -> str:
    """The bench figures as a text table."""
    rows = [
        ("(a) BatchedGuidanceEnv", r["a"], r["a"]["target"]),
        ("(b) BatchedGuidanceEnv", r["b"], r["b"]["target"]),
        ("(c) AsyncVectorEnv(GuidanceEnv)", r["c"], None),
    ]
    lines = [
        f"coopsar bench sim  scenario={r['scenario']}  cpus={r['cpu_count']}  "
        f"load(1m)={r['load_avg_1m']:.2f} -> {r['load_avg_1m_after']:.2f}",
        f"{'case':34s} {'envs':>5s} {'depth WxH':>10s} {'steps':>6s} {'env-steps/s':>12s} {'target':>8s} {'met':>4s}"
        f" {'per CPU-s':>10s}",
    ]
    for name, c, target in rows:
        h, w = c["depth_hw"]
        tgt = f"{target:>8.0f}" if target else f"{'-':>8s}"
        met = ("yes" if c["env_steps_per_s"] >= target else "no") if target else "-"
        size = f"{w}x{h}"
        rate = c["env_steps_per_s"]
        per_cpu = c.get("env_steps_per_cpu_s")
        cpu_s = f"{per_cpu:>10.0f}" if per_cpu else f"{'-':>10s}"
        lines.append(
            f"{name:34s} {c['num_envs']:>5d} {size:>10s} {c['steps']:>6d} {rate:>12.0f} {tgt} {met:>4s} {cpu_s}"
        )
    ratio_cpu = r.get("ratio_a_over_c_cpu")
    lines.append(
        f"ratio (a)/(c): {r['ratio_a_over_c']:.2f}x wall-clock"
        + (f", {ratio_cpu:.2f}x per CPU-second" if ratio_cpu else "")
    )
    return "\n".join(lines)
