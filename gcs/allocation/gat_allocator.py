"""The GAT allocator behind the :class:`~gcs.allocation.base.Allocator` interface.

Loads the shipped weights (``weights/gat.pt``), builds the epoch's graph from an
:class:`~gcs.allocation.base.AllocationState` and decodes the joint action of all asking
UAVs from one forward pass, in UAV order, each masking the tasks already chosen (the same
decoding as training, :func:`gcs.allocation.training.batch_env.run_batch`).

The distance unit (the mean start-to-task distance) is fixed at the first decision after
:meth:`GATAllocator.reset`, so features keep one scale for a whole mission.

With ``multi_start`` set (``gat-ms``, ``gat-ms-aug`` in the registry) the allocator plans
instead: at the first decision (and whenever the free tasks stop matching its plan) it
decodes one greedy mission per start, batched (:func:`gcs.allocation.decoding.multi_start`),
keeps the best one's routes, and then hands each asking UAV the next task of its route.
In the simulator the followed plan is the decoded mission, so its makespan is the plan's.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch

from coopsar.threads import use_threads
from gcs.allocation.base import IDLE, AllocationState, Assignment
from gcs.allocation.decoding import multi_start
from gcs.allocation.features import from_state, instance_scale
from gcs.allocation.model import NEG, GATAllocatorNet, idle_blocked
from gcs.allocation.solo import SoloRoute

WEIGHTS = Path(__file__).parent / "weights" / "gat.pt"


class GATAllocator:
    """Trained GAT policy.

    Args:
        net: the network (eval mode is set here).
        sample: sample from the policy instead of taking the most likely task.
        seed: random seed for sampling.
        temperature: softmax temperature when sampling (best-of-k decoding).
        multi_start: ``None`` for one greedy decision per epoch (the paper's decoding);
            ``"tasks"`` or ``"pairs"`` for multi-start planning
            (:func:`gcs.allocation.decoding.starts`).
        augment: UAV orders decoded per start with ``multi_start`` (1: none).
        replan: with ``multi_start``, decode anew at every decision epoch (receding
            horizon: the askers' moves are the starts, the UAVs in flight arrive when
            they will) instead of following the first plan.
    """

    name = "gat"

    def __init__(
        self,
        net: GATAllocatorNet,
        sample: bool = False,
        seed: int | None = None,
        temperature: float = 1.0,
        multi_start: str | None = None,
        augment: int = 1,
        replan: bool = False,
    ) -> None:
        self.net = net.eval()
        self.replan = replan
        self.sample = sample
        self.temperature = temperature
        self.multi_start = multi_start
        self.augment = augment
        self._queues: list[list[int]] | None = None
        self.plans_s: list[float] = []
        """Wall time of every multi-start decoding (one per plan)."""
        self.plan_steps_s: list[float] = []
        """Wall time of every batched decision step of those decodings."""
        self._gen = torch.Generator()
        if seed is not None:
            self._gen.manual_seed(seed)
        self._scale: float | None = None
        self._solo = SoloRoute()

    @classmethod
    def load(
        cls,
        weights: str | Path | None = None,
        sample: bool = False,
        seed: int | None = None,
        threads: int = 1,
        multi_start: str | None = None,
        augment: int = 1,
        replan: bool = False,
    ) -> GATAllocator:
        """The allocator with weights from ``weights`` (default: the shipped file), decoding
        as ``multi_start`` and ``augment`` say (see the class).

        Raises:
            FileNotFoundError: when the weights file does not exist.
            ValueError: when the file has no ``arch`` record (the first weights, feature
                set 1, no longer built) or records another feature set.
        """
        path = Path(weights) if weights else WEIGHTS
        if not path.exists():
            raise FileNotFoundError(f"GAT weights not found at {path}; train them with `coopsar train allocation`")
        use_threads(threads, numba=False)
        blob = torch.load(path, map_location="cpu", weights_only=False)
        arch = dict(blob.get("arch") or {})
        if "features" not in arch:
            raise ValueError(f"{path} has no architecture record: feature-set-1 weights are no longer supported")
        try:
            net = GATAllocatorNet(**arch)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        net.load_state_dict(blob["net"])
        temperature = float(blob.get("sample_temperature", 1.0))
        return cls(
            net,
            sample=sample,
            seed=seed,
            temperature=temperature,
            multi_start=multi_start,
            augment=augment,
            replan=replan,
        )

    def reset(self) -> None:
        self._scale = None
        self._queues = None
        self._solo.reset()

    @torch.no_grad()
    def probabilities(self, state: AllocationState) -> np.ndarray:
        """``(N, M+1)`` action probabilities of every UAV (column 0 idle), before decoding."""
        if self._scale is None:
            self._scale = instance_scale(state.dist, state.n_uavs)
        logits = self.net.logits(from_state(state, self._scale))[0]
        return torch.softmax(logits, dim=-1).numpy()

    @torch.no_grad()
    def allocate(self, state: AllocationState) -> Assignment:
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        if not state.needs.any():
            return out
        if state.n_uavs == 1:
            return self._solo.allocate(state)  # an order to choose, not an allocation (see solo.py)
        if self._scale is None:
            self._scale = instance_scale(state.dist, state.n_uavs)
        if self.multi_start is not None:
            return self._follow(state)
        logits = self.net.logits(from_state(state, self._scale))[0]
        taken = torch.zeros(state.n_tasks + 1, dtype=torch.bool)
        needs = torch.as_tensor(state.needs)[None]
        held = torch.as_tensor(np.where(state.held == IDLE, -1, state.held))[None]
        assigned = torch.zeros(1, dtype=torch.bool)
        for u in np.flatnonzero(state.needs):
            lg = logits[u].masked_fill(taken, NEG)
            if (lg[1:] <= NEG / 2).all():
                continue
            if bool(idle_blocked(needs, held, int(u), assigned)[0]):
                lg[0] = NEG
            if self.sample:
                choice = int(torch.multinomial(torch.softmax(lg / self.temperature, dim=-1), 1, generator=self._gen))
            else:
                choice = int(torch.argmax(lg))
            if choice > 0:
                taken[choice] = True
                assigned[0] = True
            out[u] = choice - 1
        return out

    def _plan(self, state: AllocationState) -> None:
        """Multi-start decode the free tasks from ``state``; keep the best routes as queues.

        The UAVs in flight fly to their held tasks first; they are free after the
        difference between their distance flown (that leg included) and the askers'
        (equal speeds; exact while nobody has waited idle).
        """
        left = np.flatnonzero(~state.visited)
        free = state.available()[left]
        n = state.n_uavs
        idx = np.concatenate([np.arange(n), n + left])
        held = np.where(state.held[left] == IDLE, -1, state.held[left])
        now = float(state.travelled[state.needs].max()) if state.needs.any() else 0.0
        busy = np.maximum(state.travelled - now, 0.0)
        assert self._scale is not None
        plan = multi_start(
            self.net,
            state.dist[np.ix_(idx, idx)],
            n,
            self._scale,
            offsets=state.travelled,
            augment=self.augment,
            mode=self.multi_start or "tasks",
            askers=state.needs,
            held=held,
            busy=busy,
        )
        self.plans_s.append(plan.wall_s)
        self.plan_steps_s.extend(plan.step_s)
        assert all(free[k] for r in plan.routes for k in r)
        queues = [[int(left[k]) for k in r] for r in plan.routes]
        if self._queues is not None and _costs(state, self._queues).max() <= plan.makespan + 1e-9:
            return  # the plan being followed is no worse (route costs do not depend on timing)
        self._queues = queues

    def _follow(self, state: AllocationState) -> Assignment:
        """Each asker's next planned task; a new plan first when the free tasks are not the
        plan's remaining ones (first call, tasks added or taken elsewhere), or at every
        epoch with ``replan`` (kept only when cheaper than the rest of the current plan)."""
        free = set(np.flatnonzero(state.available()).tolist())
        if self._queues is not None and free != {k for q in self._queues for k in q}:
            self._queues = None
        if self._queues is None or self.replan:
            self._plan(state)
        assert self._queues is not None
        out = np.full(state.n_uavs, IDLE, dtype=np.int64)
        for u in np.flatnonzero(state.needs):
            if self._queues[u]:
                out[u] = self._queues[u].pop(0)
        return out


def _costs(state: AllocationState, queues: list[list[int]]) -> np.ndarray:
    """``(N,)`` distance each UAV will have flown after its queue (from its row's node)."""
    n = state.n_uavs
    out = state.travelled.astype(np.float64).copy()
    for u, q in enumerate(queues):
        nodes = [u] + [n + k for k in q]
        out[u] += float(sum(state.dist[a, b] for a, b in itertools.pairwise(nodes)))
    return out
