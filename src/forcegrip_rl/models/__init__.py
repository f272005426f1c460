"""ForceGrip networks: per-subset observation encoders, policy and value heads.

Importable on its own (no env or simulator needed)::

    from forcegrip_rl.models import ModelConfig, make_agent
    agent = make_agent(ModelConfig(el_off=False))
    agent.policy(td)   # td holds ("obs", "hand"|"object"|"gvs"|"lvs"|"task"); writes "action"
"""

from forcegrip_rl.models.encoders import (
    GlobalVoxelEncoder,
    GlobalVoxelMLPEncoder,
    LocalVoxelEncoder,
    ObservationEncoder,
    VectorEncoder,
)
from forcegrip_rl.models.policy import (
    ACTION_DIM,
    NET_IN_KEYS,
    NORMALIZED_KEYS,
    OBS_KEYS,
    ForceGripAgent,
    ModelConfig,
    ObsNormalizer,
    PolicyNet,
    RunningMeanStd,
    ValueNet,
    ValueNormalizer,
    format_parameter_counts,
    make_agent,
    parameter_counts,
)

__all__ = [
    "ACTION_DIM",
    "NET_IN_KEYS",
    "NORMALIZED_KEYS",
    "OBS_KEYS",
    "ForceGripAgent",
    "GlobalVoxelEncoder",
    "GlobalVoxelMLPEncoder",
    "LocalVoxelEncoder",
    "ModelConfig",
    "ObsNormalizer",
    "ObservationEncoder",
    "PolicyNet",
    "RunningMeanStd",
    "ValueNet",
    "ValueNormalizer",
    "VectorEncoder",
    "format_parameter_counts",
    "make_agent",
    "parameter_counts",
]
