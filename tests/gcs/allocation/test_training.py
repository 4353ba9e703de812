"""Training pieces: feature set 2, DAgger collection with the student flying, the imitation loss."""

from __future__ import annotations

import math

import numpy as np
import torch

from gcs.allocation.base import IDLE, AllocationState
from gcs.allocation.features import NODE_DIMS, PAIR_DIMS, from_state, instance_scale, node_features, pair_features
from gcs.allocation.imitation import collect, imitation_loss, stack, student_of
from gcs.allocation.model import GATAllocatorNet
from gcs.allocation.teacher import PlanTeacher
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


def test_feature_set_2_shapes_and_values() -> None:
    state = _state()
    ep = from_state(state)
    nodes, pairs = node_features(ep, 2), pair_features(ep, 2)
    assert nodes.shape == (1, 12, NODE_DIMS[2]) and pairs.shape == (1, 3, 9, PAIR_DIMS[2])
    assert torch.equal(nodes[..., : NODE_DIMS[1]], node_features(ep, 1))
    assert torch.equal(pairs[..., : PAIR_DIMS[1]], pair_features(ep, 1))
    free = torch.as_tensor(state.available())
    share = nodes[0, :3, NODE_DIMS[1]]
    assert abs(float(share.sum()) - 1.0) < 1e-5  # every free task has exactly one first arrival
    rank = pairs[0, :, free, PAIR_DIMS[1]]
    assert float(rank.min()) == 0.0 and float(rank.max()) < 1.0
    regret = pairs[0, :, free, PAIR_DIMS[1] + 1]
    assert torch.allclose(regret.min(dim=1).values, torch.zeros(3), atol=1e-6)
    mine = pairs[0, :, free, PAIR_DIMS[1] + 2]
    assert torch.all(mine.sum(dim=0) >= 1)


def test_dagger_collection_labels_the_students_states() -> None:
    inst = random_instance(3, 3, 8)
    dist = inst.dist / instance_scale(inst.dist, 3)
    torch.manual_seed(0)
    net = GATAllocatorNet(features=2).train()
    rng = np.random.default_rng(0)
    samples = collect(dist, 3, PlanTeacher(), rng, 0.0, student_of(net), beta=0.0)
    assert net.training  # the student ran in eval mode and gave training mode back
    assert samples and all(s.epoch.needs.any() for s in samples)
    for s in samples:
        lab = s.labels
        assert np.all(lab[~s.epoch.needs[0].numpy()] == -1)
        free = s.epoch.available()[0].numpy()
        assert all(free[k] for k in lab if k >= 0)
    ep, labels, _ = stack(samples[:4])
    loss, agree = imitation_loss(net, ep, labels)
    assert torch.isfinite(loss) and 0.0 <= agree <= 1.0
    loss.backward()
    assert net.pre.weight.grad is not None


def test_cold_sampling_approaches_greedy_decoding() -> None:
    from gcs.allocation.batch_env import run_batch

    inst = random_instance(7, 3, 10)
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 3), dtype=torch.float32)[None]
    torch.manual_seed(1)
    net = GATAllocatorNet(features=2).eval()
    with torch.no_grad():
        greedy = run_batch(net, d, 3, sample=False)
        gen = torch.Generator().manual_seed(0)
        cold = run_batch(net, d.repeat(4, 1, 1), 3, sample=True, generator=gen, temperature=1e-4)
    assert torch.allclose(cold.makespan, greedy.makespan.expand(4))


def test_feature_set_3_silences_visited_tasks() -> None:
    from gcs.allocation.features import EDGE_DIMS, graph_edges

    ep = from_state(_state())
    ei, ea = graph_edges(ep, 3)
    p = ep.dist.shape[1]
    assert ea.shape == (ei.shape[1], EDGE_DIMS[3])
    silent = {3 + 0, 3 + 4}  # the visited tasks' node indices
    sources = ei[0].tolist()
    for node in silent:
        out = [d for s, d in zip(sources, ei[1].tolist(), strict=True) if s == node]
        assert out == [node]  # only the self-loop is left
    assert ei.shape[1] == p * p - len(silent) * (p - 1)
    assert torch.allclose(ea[:, 0], ep.dist[0][ei[0], ei[1]])
    assert torch.all((ea[:, 1:] > 0) & (ea[:, 1:] <= 1))
    full, dist = graph_edges(ep, 2)
    assert full.shape[1] == p * p and dist.shape == (p * p, 1)


def test_training_keeps_a_moving_average_and_resumes(tmp_path) -> None:
    from gcs.allocation.train import TrainConfig, train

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
        ema_decay=0.998,
    )
    best = train(cfg)
    ck = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert "ema" in ck and ck["state"]["it"] > 0
    blob = torch.load(best, weights_only=False)
    assert blob["arch"] == {"features": 2, "head_dim": 16}
    net = GATAllocatorNet(**blob["arch"])
    net.load_state_dict(blob["net"])
    it = ck["state"]["it"]
    train(TrainConfig(**{**cfg.__dict__, "minutes": 0.25}))
    again = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    assert again["state"]["it"] > it and again["state"]["phase"] == "rl"


def test_recorded_missions_replay_exactly_and_give_their_cross_entropy() -> None:
    from gcs.allocation.batch_env import run_batch

    inst = random_instance(11, 3, 9)
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 3), dtype=torch.float32)[None].repeat(5, 1, 1)
    torch.manual_seed(2)
    net = GATAllocatorNet(features=2).eval()
    record: list[torch.Tensor] = []
    with torch.no_grad():
        gen = torch.Generator().manual_seed(3)
        flown = run_batch(net, d, 3, sample=True, generator=gen, record=record)
        replay = run_batch(net, d, 3, sample=False, forced=record)
        greedy = run_batch(net, d, 3, sample=False)
    assert all(r.shape == (5, 3) for r in record)
    assert int(sum((r > 0).sum() for r in record)) == 5 * 9  # every task chosen once per mission
    assert torch.allclose(replay.makespan, flown.makespan) and torch.allclose(replay.total, flown.total)
    assert float(replay.imitation) > 0.0
    # a replay of the greedy mission's own decisions costs the cross-entropy of the argmax
    own: list[torch.Tensor] = []
    with torch.no_grad():
        run_batch(net, d[:1], 3, sample=False, record=own)
        again = run_batch(net, d[:1], 3, sample=False, forced=own)
    assert torch.allclose(again.makespan, greedy.makespan[:1])
    # the argmax of at most 10 open columns (9 tasks + idle) has probability >= 1/10
    assert 0.0 <= float(again.imitation) <= math.log(10) + 1e-5


def test_self_imitation_targets_the_best_mission_and_trains() -> None:
    from gcs.allocation.train import TrainConfig, self_imitation_loss

    insts = [random_instance(20 + i, 2, 8) for i in range(3)]
    dist = np.stack([i.dist / instance_scale(i.dist, 2) for i in insts]).astype(np.float32)
    torch.manual_seed(4)
    net = GATAllocatorNet(features=2).train()
    loss, info = self_imitation_loss(net, dist, 2, TrainConfig(si_samples=6))
    assert net.training
    assert torch.isfinite(loss) and float(loss.detach()) >= 0.0
    assert 0.0 <= info["si_gain"] < 1.0  # the best of greedy + samples is never worse than greedy
    loss.backward()
    assert net.pre.weight.grad is not None and torch.isfinite(net.pre.weight.grad).all()


def test_first_epoch_sample_places_every_uav_like_the_teachers_plan() -> None:
    from gcs.allocation.imitation import first_epoch

    inst = random_instance(31, 2, 8)
    dist = inst.dist / instance_scale(inst.dist, 2)
    teacher = PlanTeacher()
    sample = first_epoch(dist, 2, teacher)
    assert bool(sample.epoch.needs.all()) and not bool(sample.epoch.visited.any())
    state = AllocationState(dist, np.zeros(8, bool), np.full(8, IDLE, dtype=np.int64), np.ones(2, bool))
    plan = teacher.plan(state)
    assert sample.labels.tolist() == [r[0] if r else -1 for r in plan]
    assert len(set(sample.labels.tolist()) - {-1}) == sum(1 for r in plan if r)


def test_second_phase_keeps_batchnorm_statistics_when_frozen() -> None:
    from gcs.allocation.train import TrainConfig, reinforce_loss, self_imitation_loss

    insts = [random_instance(40 + i, 3, 7) for i in range(2)]
    dist = np.stack([i.dist / instance_scale(i.dist, 3) for i in insts]).astype(np.float32)
    for step in (reinforce_loss, self_imitation_loss):
        for frozen in (True, False):
            torch.manual_seed(5)
            net = GATAllocatorNet(features=2).train()
            before = net.bn.running_mean.clone()
            loss, _ = step(net, dist, 3, TrainConfig(samples=4, si_samples=3, freeze_bn=frozen))
            loss.backward()
            assert net.training
            assert torch.equal(net.bn.running_mean, before) == frozen, (step.__name__, frozen)


def test_decisions_of_the_best_mission_are_picked_per_instance() -> None:
    from gcs.allocation.train import _decisions_of

    greedy = [torch.tensor([[1, 2], [3, 4]]), torch.tensor([[5, -1], [6, 7]])]
    # two instances x two samples each, instance-major; the samples run one epoch longer
    sampled = [torch.tensor([[10, 11], [12, 13], [14, 15], [16, 17]]) + e * 100 for e in range(3)]
    out = _decisions_of(greedy, sampled, torch.tensor([2, 0]))
    assert [o.tolist() for o in out] == [[[12, 13], [3, 4]], [[112, 113], [6, 7]], [[212, 213], [-1, -1]]]


def test_training_batches_draw_task_counts_from_the_configured_range() -> None:
    from gcs.allocation.instance import generated
    from gcs.allocation.train import TrainConfig, sample_batch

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


def test_sampling_one_epoch_follows_the_greedy_mission_elsewhere() -> None:
    from gcs.allocation.batch_env import run_batch

    inst = random_instance(51, 2, 9)
    d = torch.as_tensor(inst.dist / instance_scale(inst.dist, 2), dtype=torch.float32)[None]
    torch.manual_seed(6)
    net = GATAllocatorNet(features=2).eval()
    greedy: list[torch.Tensor] = []
    tried: list[torch.Tensor] = []
    with torch.no_grad():
        base = run_batch(net, d, 2, sample=False, record=greedy)
        gen = torch.Generator().manual_seed(7)
        alt = run_batch(
            net, d.repeat(48, 1, 1), 2, sample=True, sample_epoch=1, generator=gen, record=tried, temperature=0.1
        )
    assert torch.equal(tried[0], greedy[0].repeat(48, 1))  # epoch 0 is decoded greedily
    same = (tried[1] == greedy[1]).all(dim=1)
    assert bool(same.any()) and not bool(same.all())  # epoch 1 is sampled
    # a copy that happened to take the greedy decision at epoch 1 flies the greedy mission
    assert torch.allclose(alt.makespan[same], base.makespan.expand(int(same.sum())))


def test_rollout_label_is_the_cheapest_greedy_completion_and_trains() -> None:
    from gcs.allocation.batch_env import run_batch
    from gcs.allocation.train import TrainConfig, rollout_label, rollout_loss

    insts = [random_instance(60 + i, 3, 8) for i in range(4)]
    dist = np.stack([i.dist / instance_scale(i.dist, 3) for i in insts]).astype(np.float32)
    torch.manual_seed(8)
    net = GATAllocatorNet(features=2).train()
    cfg = TrainConfig(rollout_candidates=8, rollout_first_share=1.0)
    d = torch.as_tensor(dist)
    t, label, cost = rollout_label(net, d, 3, cfg, np.random.default_rng(0))
    assert t == 0 and label.shape == (4, 3) and cost.shape == (4, 9)
    assert (label >= 0).all()  # every UAV asks at the first epoch (0: idle)
    net.eval()
    with torch.no_grad():
        res = run_batch(net, d, 3, sample=False, forced=[label] + [torch.full_like(label, -1)] * 4 * 11)
    net.train()
    best = cost.min(dim=1).values
    assert torch.allclose(res.makespan + cfg.total_weight * res.total, best, atol=1e-5)
    assert bool((best <= cost[:, 0] + 1e-6).all()) and bool((best < cost[:, 0] - 1e-6).any())
    loss, info = rollout_loss(net, dist, 3, cfg, np.random.default_rng(0))
    assert net.training and torch.isfinite(loss) and float(loss.detach()) > 0.0
    assert info["epoch"] == 0 and 0.0 < info["rollout_gain"] < 1.0
    loss.backward()
    assert net.pre.weight.grad is not None and torch.isfinite(net.pre.weight.grad).all()
    late = TrainConfig(rollout_candidates=4, rollout_first_share=0.0)
    t_late, _, _ = rollout_label(net, d, 3, late, np.random.default_rng(1))
    assert t_late >= 1
