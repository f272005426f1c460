"""`make_env`: the ForceGrip environment, base env + transform chain, in one call."""

from __future__ import annotations

import torch
from torchrl.envs import CatTensors, Compose, RewardSum, StepCounter

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.curriculum import Curriculum
from forcegrip_rl.envs.config import CAN_SIZE, EnvConfig, dataclass_from_dict
from forcegrip_rl.envs.forcegrip_env import ForceGripEnv
from forcegrip_rl.envs.transformed_env import ForceGripTransformedEnv
from forcegrip_rl.sim import HandConfig, ObjectConfig, SimConfig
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
from forcegrip_rl.transforms.observations import OBJECT_PARTS, TASK_PARTS

__all__ = ["make_env", "make_sim_config"]


def make_sim_config(cfg: EnvConfig, num_envs: int, device, seed: int) -> SimConfig:
    """The SimConfig for ``cfg`` (its ``sim`` overrides applied; "can" objects for can squeeze)."""
    sim = dict(cfg.sim)
    hand = dataclass_from_dict(HandConfig, sim.pop("hand", {}), "EnvConfig.sim.hand")
    obj = dict(sim.pop("object", {}))
    if cfg.object_shape == "can":
        obj.update(
            types=("cylinder",),
            fixed_size=CAN_SIZE,
            random_rotation=False,
            offset_min=(0.0, 0.0, 0.0),
            offset_max=(0.0, 0.0, 0.0),
        )
    obj = dataclass_from_dict(ObjectConfig, obj, "EnvConfig.sim.object")
    for key in ("num_worlds", "device", "seed"):
        if key in sim:
            raise ValueError(f"EnvConfig.sim must not set {key!r}; pass it to make_env")
    return dataclass_from_dict(
        SimConfig,
        {**sim, "num_worlds": num_envs, "device": str(device), "seed": seed, "hand": hand, "object": obj},
        "EnvConfig.sim",
    )


def make_env(cfg: EnvConfig | None = None, num_envs: int = 4, device="cpu", seed: int = 0) -> ForceGripTransformedEnv:
    """Build the ForceGrip env: ``ForceGripEnv`` + trigger, trigger history, wrist motion, voxel and
    surface sensors, force and proximity rewards, observation groups ("obs": hand, object, gvs, lvs,
    task), a 90-decision limit (StepCounter, truncation) and episode reward sums.

    The returned env has ``env.curriculum`` (:class:`~forcegrip_rl.curriculum.Curriculum`), and
    ``env.get_rng_state()`` / ``env.set_rng_state()`` (the one generator everything draws from).
    """
    cfg = cfg or EnvConfig()
    sim_cfg = make_sim_config(cfg, num_envs, device, seed)
    base = ForceGripEnv(sim_cfg, termination_distance=cfg.termination_distance)
    spec = load_hand_spec()
    trigger = TriggerSignal(
        sim_cfg.decision_dt,
        freq_range=cfg.trigger_freq_range,
        amp_range=cfg.trigger_amp_range,
        offset_range=cfg.trigger_offset_range,
        noise_std=cfg.trigger_noise_std,
        noise_clip=cfg.trigger_noise_clip,
    )
    if cfg.trigger_levels is not None:
        levels = torch.tensor(cfg.trigger_levels, device=base.device)
        trigger.fixed_levels = levels[torch.arange(num_envs, device=base.device) % len(levels)]
    wrist = WristMotion(max_lin_acc=cfg.wrist_max_lin_acc, max_ang_acc_deg=cfg.wrist_max_ang_acc_deg)
    transforms = [
        trigger,
        TriggerHistory(cfg.trigger_history),
        wrist,
        VoxelSensors(spec, num_envs, base.sim.device),
        SurfaceSensors(spec, num_envs, base.sim.device),
        ForceReward(cfg.f_max, cfg.force_reward_coef),
        ProximityReward(spec.proximity_weight, cfg.proximity_coef, enabled=cfg.proximity_reward),
        CatTensors(list(OBJECT_PARTS), ("obs", "object"), del_keys=False, sort=False),
        CatTensors(list(TASK_PARTS), ("obs", "task"), del_keys=False, sort=False),
        StepCounter(max_steps=cfg.episode_length),
        RewardSum(),
    ]
    if cfg.flat_observation:
        transforms.append(FlatObservation(cfg.flat_frame))
    env = ForceGripTransformedEnv(base, Compose(*transforms))
    env.curriculum = Curriculum(cfg.curriculum, trigger, wrist, cfg.schedule)
    env.get_rng_state = base.get_rng_state
    env.set_rng_state = base.set_rng_state
    return env
