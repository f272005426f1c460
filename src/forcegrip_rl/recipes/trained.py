"""A trained run's parts, rebuilt from its checkpoint: the config, the agent, the env it was trained
in (shared by evaluate, export, play, view and the training's P1 gate; no command line here)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from forcegrip_rl.envs import EnvConfig, ForceGripTransformedEnv, make_env
from forcegrip_rl.layout import group_sizes
from forcegrip_rl.models import ForceGripAgent, make_agent
from forcegrip_rl.recipes.config import RecipeConfig, check_env, config_from_dict

__all__ = ["PHASES", "checkpoint_env", "env_config", "load_agent", "paper_label"]


def paper_label(cfg: RecipeConfig) -> str:
    """The Table 2 column a config reproduces: EL-off, PR-off, or its curriculum (C1..C6)."""
    if cfg.model.el_off:
        return "EL-off"
    if not cfg.env.proximity_reward:
        return "PR-off"
    return cfg.env.curriculum


def load_agent(ckpt: Mapping[str, Any], device: torch.device) -> tuple[RecipeConfig, ForceGripAgent]:
    """The checkpoint's config and its agent (eval mode) on ``device``."""
    cfg = config_from_dict(ckpt["config"], notify_deprecated=False)
    agent = make_agent(cfg.model, device, group_sizes(trigger_history=cfg.env.trigger_history))
    agent.load_state_dict(ckpt["model"])
    return cfg, agent.eval()


def env_config(base: EnvConfig, overrides: Mapping[str, Any]) -> EnvConfig:
    """``base`` with the table ``overrides`` applied (nested groups key by key), checked by the
    config loader and by building the env's simulator-free parts (a ConfigError names a bad key
    or value)."""
    return check_env(EnvConfig.from_dict(overrides, base))


PHASES = ("final", "trained")
"""Curriculum phases a checkpoint's env can run in (:func:`checkpoint_env`)."""


def checkpoint_env(
    cfg: RecipeConfig,
    ckpt: Mapping[str, Any],
    num_envs: int,
    device: torch.device,
    seed: int,
    overrides: Mapping[str, Any],
    phase: str = "trained",
) -> ForceGripTransformedEnv:
    """The training env of ``cfg`` with ``overrides``, in a curriculum phase: ``"trained"``, the
    phase of the checkpoint's last trained epoch; ``"final"``, the curriculum's last stage, the
    whole task (every curriculum ends with trigger variation and wrist motion: P3 or P3-b), whatever
    epoch the checkpoint reached."""
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {', '.join(PHASES)}, got {phase!r}")
    env = make_env(env_config(cfg.env, overrides), num_envs, device, seed)
    env.curriculum.load_state_dict(ckpt["curriculum"])
    epoch = max(ckpt["epoch"] - 1, 0)
    env.curriculum.advance(max(epoch, env.curriculum.stage_starts[-1]) if phase == "final" else epoch)
    return env
