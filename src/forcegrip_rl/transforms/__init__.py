"""ForceGrip's env transforms: trigger, wrist motion, geometry sensors, rewards, flat observation."""

from forcegrip_rl.transforms.observations import FlatObservation, unity_x_mask
from forcegrip_rl.transforms.rewards import ForceReward, ProximityReward, force_reward, proximity_reward
from forcegrip_rl.transforms.sensing import SurfaceSensors, VoxelSensors
from forcegrip_rl.transforms.trigger import TriggerHistory, TriggerSignal
from forcegrip_rl.transforms.wrist import WristMotion

__all__ = [
    "FlatObservation",
    "ForceReward",
    "ProximityReward",
    "SurfaceSensors",
    "TriggerHistory",
    "TriggerSignal",
    "VoxelSensors",
    "WristMotion",
    "force_reward",
    "proximity_reward",
    "unity_x_mask",
]
