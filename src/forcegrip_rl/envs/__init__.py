"""The ForceGrip RL environment (TorchRL)."""

from forcegrip_rl.envs.config import CAN_SIZE, DECISION_HZ, EPISODE_DECISIONS, EnvConfig
from forcegrip_rl.envs.factory import check_env_config, make_env, make_sim_config
from forcegrip_rl.envs.forcegrip_env import ForceGripEnv
from forcegrip_rl.envs.transformed_env import ForceGripTransformedEnv

__all__ = [
    "CAN_SIZE",
    "DECISION_HZ",
    "EPISODE_DECISIONS",
    "EnvConfig",
    "ForceGripEnv",
    "ForceGripTransformedEnv",
    "check_env_config",
    "make_env",
    "make_sim_config",
]
