"""Inference for the onboard loop: the trained guidance actor and the APF controller.

Both policies take one UAV's normalised observation (``coopsar.guidance_io``) and return the
normalised action ``[v_x, omega, v_z]`` in [-1, 1]^3; the safety layer (``agents.safety``)
turns it into a physical command. ``ApfPolicy`` is the paper's APF reference controller
flown on its own, the fallback when no weights load and the reference in evaluations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from coopsar.apf import reference_action
from coopsar.guidance_io import ALT_ERROR_SCALE, SCAN_MAX, SCAN_SECTORS, STATE_DIM

WEIGHTS_DIR = Path(__file__).parent / "weights"
SHIPPED_WEIGHTS = WEIGHTS_DIR / "guidance_actor.pt"


class Policy(Protocol):
    """Anything with the guidance ``act`` signature."""

    def act(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]: ...


def _check(depth: NDArray, scan: NDArray, state: NDArray, batched: bool) -> None:
    lead = 1 if batched else 0
    if np.ndim(scan) != 1 + lead or np.shape(scan)[-1] != SCAN_SECTORS:
        raise ValueError(f"scan must have shape {'(N, ' if batched else '('}{SCAN_SECTORS},), got {np.shape(scan)}")
    if np.ndim(state) != 1 + lead or np.shape(state)[-1] != STATE_DIM:
        raise ValueError(f"state must have shape {'(N, ' if batched else '('}{STATE_DIM},), got {np.shape(state)}")
    if np.ndim(depth) != 3 + lead or np.shape(depth)[lead] != 1:
        raise ValueError(f"depth must have shape {'(N, ' if batched else '('}1, H, W), got {np.shape(depth)}")


class ApfPolicy:
    """The APF reference controller, reconstructed from the normalised observation.

    ``theta = atan2(state[1], state[2])``, altitude error ``state[3] * 2 m`` (saturating at
    2 m, where ``v_z*`` is saturated anyway) and scan metres ``scan * 6 m``. The depth image is
    not used.
    """

    def act(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]:
        _check(depth, scan, state, batched=False)
        return self.act_batch(np.asarray(depth)[None], np.asarray(scan)[None], np.asarray(state)[None])[0]

    def act_batch(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]:
        """``(N, ...)`` observations -> ``(N, 3)`` actions."""
        s = np.asarray(state, dtype=np.float64)
        theta = np.arctan2(s[:, 1], s[:, 2])
        dz = s[:, 3] * ALT_ERROR_SCALE
        return reference_action(theta, np.zeros_like(dz), dz, np.asarray(scan, np.float64) * SCAN_MAX)


class GuidancePolicy:
    """The trained actor (encoder + actor head) in inference mode on the CPU."""

    def __init__(self, actor: object, meta: dict) -> None:
        import torch

        self._torch = torch
        self.actor = actor
        self.meta = meta
        self.depth_shape = tuple(actor.cfg.depth_shape)

    @classmethod
    def load(cls, path: str | Path | None = None) -> GuidancePolicy:
        """Load an exported actor (``None``: the shipped weights).

        Accepts both an exported actor file and a training checkpoint (``agent.pt``).

        Raises:
            FileNotFoundError: if the file does not exist.
            ValueError: if it is not a guidance actor or checkpoint.
        """
        import torch

        from agents.guidance.networks import Actor, NetworkConfig

        p = Path(path) if path is not None else SHIPPED_WEIGHTS
        if not p.is_file():
            raise FileNotFoundError(f"guidance weights not found: {p}")
        d = torch.load(p, map_location="cpu", weights_only=False)
        if not isinstance(d, dict) or "net_cfg" not in d:
            raise ValueError(f"{p} is not a coopsar guidance actor or checkpoint")
        if "state" in d:
            state, meta = d["state"], d.get("meta", {})
        elif "agent" in d:
            state = {k: v for k, v in d["agent"]["net"].items() if k.startswith(("encoder.", "actor."))}
            meta = {"checkpoint": str(p), "env_steps": d.get("env_steps")}
        else:
            state = {k: v for k, v in d["net"].items() if k.startswith(("encoder.", "actor."))}
            meta = {"checkpoint": str(p)}
        net_cfg = NetworkConfig.from_dict(d["net_cfg"] if "net_cfg" in d else d["agent"]["net_cfg"])
        actor = Actor(net_cfg)
        actor.load_state_dict(state)
        actor.eval()
        return cls(actor, meta)

    def act(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]:
        """One observation -> ``(3,)`` normalised action."""
        _check(depth, scan, state, batched=False)
        return self.act_batch(np.asarray(depth)[None], np.asarray(scan)[None], np.asarray(state)[None])[0]

    def act_batch(self, depth: NDArray, scan: NDArray, state: NDArray) -> NDArray[np.float64]:
        """``(N, ...)`` observations -> ``(N, 3)`` actions."""
        torch = self._torch
        _check(depth, scan, state, batched=True)
        if tuple(np.shape(depth)[-2:]) != self.depth_shape:
            raise ValueError(f"depth image must be {self.depth_shape} (H, W) for these weights, got {np.shape(depth)}")
        with torch.inference_mode():
            a = self.actor(
                torch.as_tensor(np.asarray(depth, np.float32)),
                torch.as_tensor(np.asarray(scan, np.float32)),
                torch.as_tensor(np.asarray(state, np.float32)),
            )
        return a.numpy().astype(np.float64)
