"""What the transforms share: the mask of the worlds a reset concerns."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["is_full_reset", "reset_mask"]


def reset_mask(tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> torch.Tensor:
    """(N,) bool of the envs being reset (all when the reset carries no "_reset" entry: a full
    reset). Transforms write fresh values only where it is True and keep the others' (the env's
    every-decision reset passes the done mask, often all False)."""
    n = tensordict_reset.batch_size[0]
    if is_full_reset(tensordict):
        return torch.ones(n, dtype=torch.bool, device=tensordict_reset.device)
    return tensordict.get("_reset").reshape(n).to(tensordict_reset.device)


def is_full_reset(tensordict: TensorDictBase | None) -> bool:
    """True for a reset of every env (``env.reset()``), known without reading any device value."""
    return tensordict is None or "_reset" not in tensordict.keys()
