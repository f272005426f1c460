"""Every random stream a run draws from, as a checkpointable state."""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

__all__ = ["global_rng_state", "preserved_rng", "rng_state", "set_global_rng_state", "set_rng_state"]


def global_rng_state() -> dict[str, Any]:
    """The process-wide streams: python, numpy, torch CPU and CUDA."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_global_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def rng_state(env: Any) -> dict[str, Any]:
    """The process-wide streams and the env's own (``env.get_rng_state()``)."""
    return {**global_rng_state(), "env": env.get_rng_state()}


def set_rng_state(state: dict[str, Any], env: Any) -> bool:
    """Restore the process-wide streams and the env's; False when the env's stream could not be
    restored exactly (saved on another device type: ``env.set_rng_state`` re-seeds it). A state
    without the env's stream (None) restores the process-wide streams alone."""
    set_global_rng_state(state)
    if state["env"] is not None:
        return env.set_rng_state(state["env"]) is not False
    return True


@contextlib.contextmanager
def preserved_rng() -> Iterator[None]:
    """Run a block (e.g. ``wandb.init``) without letting it shift the process-wide streams."""
    state = global_rng_state()
    try:
        yield
    finally:
        set_global_rng_state(state)
