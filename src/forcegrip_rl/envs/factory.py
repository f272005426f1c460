"""`make_env`: the ForceGrip environment, base env + transform chain, in one call."""

from __future__ import annotations

import dataclasses

import torch
from torchrl.envs import CatTensors, Compose, RewardSum, StepCounter

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.curriculum import Curriculum
from forcegrip_rl.envs.config import CAN_SIZE, EnvConfig
from forcegrip_rl.envs.forcegrip_env import ForceGripEnv
from forcegrip_rl.envs.transformed_env import ForceGripTransformedEnv
from forcegrip_rl.layout import OBJECT_PARTS, TASK_PARTS
from forcegrip_rl.sim import SimConfig
from forcegrip_rl.transforms import (
    FlatObservation,
    ForceReward,
    ProximityReward,
    SurfaceSensors,
    TriggerHistory,
    TriggerSignal,
    VoxelSensors,
    WristMotion,
)

__all__ = ["check_env_config", "make_env", "make_sim_config"]


def make_sim_config(cfg: EnvConfig, num_envs: int, device, seed: int) -> SimConfig:
    """The SimConfig of ``cfg.sim`` for ``num_envs`` worlds on ``device`` ("can" objects for can squeeze)."""
    physics = {f.name: getattr(cfg.sim, f.name) for f in dataclasses.fields(cfg.sim)}
    if cfg.object_shape == "can":
        physics["object"] = dataclasses.replace(
            cfg.sim.object,
            types=("cylinder",),
            fixed_size=CAN_SIZE,
            random_rotation=False,
            offset_min=(0.0, 0.0, 0.0),
            offset_max=(0.0, 0.0, 0.0),
        )
    return SimConfig(**physics, num_worlds=num_envs, device=str(device), seed=seed)


def _control_parts(cfg: EnvConfig, decision_dt: float, num_envs: int, device):
    """The transforms the curriculum and the evaluation modes address (trigger, wrist motion),
    the force reward and the curriculum: everything of the env that needs no simulator."""
    levels = track = None
    if cfg.trigger_levels is not None:
        levels = torch.tensor(cfg.trigger_levels, device=device)
        levels = levels[torch.arange(num_envs, device=device) % len(levels)]
    if cfg.trigger_track is not None:
        track = torch.tensor(cfg.trigger_track, device=device)
    trigger = TriggerSignal(
        decision_dt,
        freq_range=cfg.trigger_freq_range,
        amp_range=cfg.trigger_amp_range,
        offset_range=cfg.trigger_offset_range,
        noise_std=cfg.trigger_noise_std,
        noise_clip=cfg.trigger_noise_clip,
        fixed_levels=levels,
        track=track,
    )
    wrist = WristMotion(max_lin_acc=cfg.wrist_max_lin_acc, max_ang_acc_deg=cfg.wrist_max_ang_acc_deg)
    force = ForceReward(cfg.f_max, cfg.force_reward_coef)
    curriculum = Curriculum(cfg.curriculum, trigger, wrist, cfg.schedule, cfg.wrist_motion)
    return trigger, wrist, force, curriculum


def check_env_config(cfg: EnvConfig) -> None:
    """Build what :func:`make_env` builds before any simulator exists (the simulator's config,
    the trigger, wrist, reward and flat-observation transforms, the curriculum), so that every bad
    value fails when a config is read (``--print-config`` included), not minutes later."""
    sim = make_sim_config(cfg, 1, "cpu", 0)
    _control_parts(cfg, sim.decision_dt, 1, "cpu")
    FlatObservation(cfg.flat_frame)


def make_env(
    cfg: EnvConfig | None = None, num_envs: int | None = None, device="cpu", seed: int = 0
) -> ForceGripTransformedEnv:
    """Build the ForceGrip env: ``ForceGripEnv`` + trigger, trigger history, wrist motion, voxel and
    surface sensors, force and proximity rewards, observation groups ("obs": hand, object, gvs, lvs,
    task), an ``episode_length`` decision limit (StepCounter, truncation) and episode reward sums.

    ``num_envs`` (default ``cfg.num_envs``, which must then be >= 1) is the number of worlds. The
    returned :class:`ForceGripTransformedEnv` declares its ``config``, ``curriculum``, ``trigger``,
    ``wrist``, ``decision_dt`` and ``get_rng_state()`` / ``set_rng_state()``.
    """
    cfg = cfg or EnvConfig()
    num_envs = num_envs if num_envs is not None else cfg.num_envs
    if num_envs < 1:
        raise ValueError(
            f"make_env needs num_envs >= 1 (EnvConfig.num_envs = 0 is the recipe's device default), got {num_envs}"
        )
    cfg = dataclasses.replace(cfg, num_envs=num_envs)
    sim_cfg = make_sim_config(cfg, num_envs, device, seed)
    base = ForceGripEnv(sim_cfg, termination_distance=cfg.termination_distance)
    spec = load_hand_spec()
    trigger, wrist, force, curriculum = _control_parts(cfg, sim_cfg.decision_dt, num_envs, base.device)
    transforms = [
        trigger,
        TriggerHistory(cfg.trigger_history),
        wrist,
        VoxelSensors(spec, num_envs, base.sim.device, base.mesh_id),
        SurfaceSensors(spec, num_envs, base.sim.device, base.mesh_id),
        force,
        ProximityReward(spec.proximity_weight, cfg.proximity_coef, enabled=cfg.proximity_reward),
        CatTensors(list(OBJECT_PARTS), ("obs", "object"), del_keys=False, sort=False),
        CatTensors(list(TASK_PARTS), ("obs", "task"), del_keys=False, sort=False),
        StepCounter(max_steps=cfg.episode_length),
        RewardSum(),
    ]
    if cfg.flat_observation:
        transforms.append(FlatObservation(cfg.flat_frame))
    return ForceGripTransformedEnv(
        base, Compose(*transforms), config=cfg, curriculum=curriculum, trigger=trigger, wrist=wrist
    )
