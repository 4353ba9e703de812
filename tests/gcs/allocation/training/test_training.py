"""Training pieces: the shipped feature set, DAgger collection with the student flying, the imitation loss."""

from __future__ import annotations

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.features import (
    BASE_NODE_DIM,
    BASE_PAIR_DIM,
    NODE_DIM,
    PAIR_DIM,
    from_state,
    instance_scale,
    node_features,
    pair_features,
)
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.training.imitation import collect, imitation_loss, stack, student_of
from gcs.allocation.training.teacher import PlanTeacher
from tests.gcs.allocation.strategies import random_instance


def _state() -> AllocationState:
    inst = random_instance(5, 3, 9)
    visited = np.zeros(9, bool)
    visited[[0, 4]] = True
    held = np.full(9, IDLE, dtype=np.int64)
    held[2] = 1
    return AllocationState(
        inst.dist, visited, held, np.array([True, False, True]), np.array([1.0, 3.0, 0.5]) * inst.dist.mean()
    )


def test_feature_set_shapes_and_values() -> None:
    state = _state()
    ep = from_state(state)
    nodes, pairs = node_features(ep), pair_features(ep)
    assert nodes.shape == (1, 12, NODE_DIM) and pairs.shape == (1, 3, 9, PAIR_DIM)
    free = torch.as_tensor(state.available())
    share = nodes[0, :3, BASE_NODE_DIM]
    assert abs(float(share.sum()) - 1.0) < 1e-5  # every free task has exactly one first arrival
    rank = pairs[0, :, free, BASE_PAIR_DIM]
    assert float(rank.min()) == 0.0 and float(rank.max()) < 1.0
    regret = pairs[0, :, free, BASE_PAIR_DIM + 1]
    assert torch.allclose(regret.min(dim=1).values, torch.zeros(3), atol=1e-6)
    mine = pairs[0, :, free, BASE_PAIR_DIM + 2]
    assert torch.all(mine.sum(dim=0) >= 1)


def test_dagger_collection_labels_the_students_states() -> None:
    inst = random_instance(3, 3, 8)
    dist = inst.dist / instance_scale(inst.dist, 3)
    torch.manual_seed(0)
    net = GATAllocatorNet().train()
    rng = np.random.default_rng(0)
    samples = collect(dist, 3, PlanTeacher(), rng, 0.0, student_of(net), beta=0.0)
    assert net.training  # the student ran in eval mode and gave training mode back
    assert samples and all(s.epoch.needs.any() for s in samples)
    for s in samples:
        lab = s.labels
        assert np.all(lab[~s.epoch.needs[0].numpy()] == -1)
        free = s.epoch.available()[0].numpy()
        assert all(free[k] for k in lab if k >= 0)
    ep, labels = stack(samples[:4])
    loss, agree = imitation_loss(net, ep, labels)
    assert torch.isfinite(loss) and 0.0 <= agree <= 1.0
    loss.backward()
    assert net.pre.weight.grad is not None


def test_cold_sampling_approaches_greedy_decoding() -> None:
    from gcs.allocation.training.batch_env import run_batch

    inst = random_instance(7, 3, 10)
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 3), dtype=torch.float32)[None]
    torch.manual_seed(1)
    net = GATAllocatorNet().eval()
    with torch.no_grad():
        greedy = run_batch(net, d, 3, sample=False)
        gen = torch.Generator().manual_seed(0)
        cold = run_batch(net, d.repeat(4, 1, 1), 3, sample=True, generator=gen, temperature=1e-4)
    assert torch.allclose(cold.makespan, greedy.makespan.expand(4))


def test_training_resumes_from_its_checkpoint(tmp_path) -> None:
    from gcs.allocation.training.train import TrainConfig, train

    cfg = TrainConfig(
        run_dir=str(tmp_path / "run"),
        minutes=0.15,
        imitation_minutes=0.1,
        pool_sizes=((2, 10, 2),),
        max_uavs=2,
        max_tasks=10,
        small_max_tasks=10,
        val_spec=((2, 10, 2),),
        eval_every_s=2.0,
        ray_workers=1,  # the single-process path (Ray: test_ray_training.py)
    )
    best = train(cfg)
    ck = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert ck["state"]["it"] > 0
    blob = torch.load(best, weights_only=False)
    assert blob["arch"] == {"features": 2, "head_dim": 16}
    net = GATAllocatorNet(**blob["arch"])
    net.load_state_dict(blob["net"])
    it = ck["state"]["it"]
    train(TrainConfig(**{**cfg.__dict__, "minutes": 0.25}))
    again = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert again["state"]["it"] > it and again["state"]["phase"] == "rl"


def test_export_writes_a_file_the_server_loads_with_the_chosen_temperature(tmp_path) -> None:
    from gcs.allocation.gat_allocator import GATAllocator
    from gcs.allocation.training.train import ARCH, TrainConfig, export

    torch.manual_seed(9)
    cfg = TrainConfig(run_dir=str(tmp_path / "run"), val_spec=((2, 6, 2),))
    best = tmp_path / "best.pt"
    torch.save({"net": GATAllocatorNet().state_dict(), "arch": ARCH, "config": cfg.__dict__}, best)
    out = tmp_path / "weights" / "gat.pt"
    temperature = export(best, out, tmp_path / "run", (1.0, 0.5))
    assert temperature in (1.0, 0.5)
    assert (tmp_path / "val_2x6x2.npz").exists()  # the run's own validation set was built
    loaded = GATAllocator.load(out)
    assert loaded.temperature == temperature and loaded.net.features == 2
    assert export(best, tmp_path / "plain.pt", tmp_path / "run") == 1.0


def test_first_epoch_sample_places_every_uav_like_the_teachers_plan() -> None:
    from gcs.allocation.training.imitation import first_epoch

    inst = random_instance(31, 2, 8)
    dist = inst.dist / instance_scale(inst.dist, 2)
    teacher = PlanTeacher()
    sample = first_epoch(dist, 2, teacher)
    assert bool(sample.epoch.needs.all()) and not bool(sample.epoch.visited.any())
    state = AllocationState(dist, np.zeros(8, bool), np.full(8, IDLE, dtype=np.int64), np.ones(2, bool))
    plan = teacher.plan(state)
    assert sample.labels.tolist() == [r[0] if r else -1 for r in plan]
    assert len(set(sample.labels.tolist()) - {-1}) == sum(1 for r in plan if r)


def test_second_phase_keeps_batchnorm_statistics_frozen() -> None:
    from gcs.allocation.training.train import TrainConfig, reinforce_loss

    insts = [random_instance(40 + i, 3, 7) for i in range(2)]
    dist = np.stack([i.dist / instance_scale(i.dist, 3) for i in insts]).astype(np.float32)
    torch.manual_seed(5)
    net = GATAllocatorNet().train()
    before = net.bn.running_mean.clone()
    loss, info = reinforce_loss(net, dist, 3, TrainConfig(samples=4), np.random.default_rng(0))
    loss.backward()
    assert info["env_steps"] >= 2 * 4 * 3  # 8 missions of 7 tasks, at least 3 epochs each
    assert net.training
    assert torch.equal(net.bn.running_mean, before)
    assert net.pre.weight.grad is not None and torch.isfinite(net.pre.weight.grad).all()


def test_pomo_starts_force_distinct_first_tasks_without_their_log_probability() -> None:
    from gcs.allocation.decoding import run_batch
    from gcs.allocation.training.train import pomo_starts

    inst = random_instance(44, 2, 6)
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 2), dtype=torch.float32)[None].repeat(6, 1, 1)
    forced = pomo_starts(1, 6, 6, np.random.default_rng(3))
    assert sorted(forced[1].tolist()) == list(range(6)) and (forced[0] == 0).all()
    torch.manual_seed(6)
    net = GATAllocatorNet().eval()
    with torch.no_grad():
        res = run_batch(net, d, 2, sample=True, generator=torch.Generator().manual_seed(0), forced=forced)
    assert [int(res.owner[b, forced[1][b]]) for b in range(6)] == [0] * 6  # UAV 0 took its forced task
    assert (res.order[torch.arange(6), forced[1]] == 0).all()  # first
    assert torch.isfinite(res.log_prob).all() and (res.log_prob > -1e6).all()  # the forced move adds no -1e9


def test_training_batches_draw_task_counts_from_the_configured_range() -> None:
    from gcs.allocation.instance import generated
    from gcs.allocation.training.train import TrainConfig, sample_batch

    pool = [(generated(900 + k, 3, 14).dist.astype(np.float32), 3) for k in range(3)]
    cfg = TrainConfig(min_uavs=2, max_uavs=3, min_tasks=6, max_tasks=8, small_max_tasks=8)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(40):
        dist, n, m = sample_batch(pool, rng, cfg)
        assert 6 <= m <= 8 and 2 <= n <= 3
        assert dist.shape[1:] == (n + m, n + m)
        seen.add(m)
    assert seen == {6, 7, 8}
