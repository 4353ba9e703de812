"""The REINFORCE rollouts on a real Ray cluster: ``ray start --head`` in a temp dir, two
workers, a few updates, then a resume from the checkpoint (``--ray-address`` semantics).

Marked ``integration`` (not ``slow``), so ``make test`` runs it: starting a Ray head takes
tens of seconds on a loaded 2-core machine.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[4]
RAY = Path(shutil.which("ray") or Path(sys.executable).with_name("ray"))


def _free_ports(count: int) -> list[int]:
    """Ports free right now on loopback (held open together, so they are distinct)."""
    socks = [socket.socket() for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A 2-CPU Ray head on free ports in a short temp dir; ``ray stop`` afterwards."""
    temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # Ray's socket paths must stay short
    port, node, obj, agent, grpc, metrics, env_agent = _free_ports(7)
    # a loopback-only throwaway cluster: token authentication off for it and for this driver
    # (Ray 2.60 turns it on by default; the head and the driver must then share one token)
    auth = {"RAY_AUTH_MODE": "disabled"}
    saved = {k: os.environ.get(k) for k in auth}
    os.environ.update(auth)
    env = os.environ | {"PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}
    cmd = [
        str(RAY), "start", "--head", "--temp-dir", str(temp), "--port", str(port), "--num-cpus", "2",
        "--node-manager-port", str(node), "--object-manager-port", str(obj),
        "--dashboard-agent-listen-port", str(agent),
        "--dashboard-agent-grpc-port", str(grpc), "--metrics-export-port", str(metrics),
        "--runtime-env-agent-port", str(env_agent), "--include-dashboard", "false", "--disable-usage-stats",
    ]  # fmt: skip
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"ray start failed:\n{out.stdout}\n{out.stderr}"
    try:
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([str(RAY), "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_rollouts_on_a_ray_cluster_train_and_resume(cluster: str, tmp_path: Path) -> None:
    import ray

    from gcs.allocation.training.train import TrainConfig, train

    cfg = TrainConfig(
        run_dir=str(tmp_path / "run"),
        minutes=10.0,
        imitation_minutes=0.0,  # straight to the REINFORCE phase, the one the workers fly
        pool_sizes=((2, 8, 3),),
        max_uavs=2,
        max_tasks=8,
        small_max_tasks=8,
        samples=4,
        episode_budget=24,
        val_spec=((2, 6, 2),),
        eval_every_s=600.0,
        ray_workers=2,
        ray_address=cluster,
        max_updates=2,
    )
    best = train(cfg)
    assert not ray.is_initialized()  # the trainer disconnected; the cluster still runs
    ck = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert ck["state"]["it"] == 2 and ck["state"]["phase"] == "rl"
    first_steps = ck["state"]["env_steps"]
    assert first_steps >= 2 * 2 * 4 * 3  # 2 updates x 2 workers x (3 instances x 4 starts) x >= 3 epochs
    assert best.exists()

    train(TrainConfig(**{**cfg.__dict__, "max_updates": 4}))
    again = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert again["state"]["it"] == 4  # resumed at 2, not restarted
    assert again["state"]["env_steps"] > first_steps
    assert not torch.equal(again["net"]["pre.weight"], ck["net"]["pre.weight"])  # the updates moved the weights
