"""Newton/Warp physics of the ForceGrip hand: no RL concepts here."""

from forcegrip_rl.sim.hand import HandConfig
from forcegrip_rl.sim.objects import OBJECT_TYPES, ObjectConfig
from forcegrip_rl.sim.simulator import GRAVITY, ContactOverflowError, HandSimulator, PhysicsConfig, SimConfig

__all__ = [
    "GRAVITY",
    "OBJECT_TYPES",
    "ContactOverflowError",
    "HandConfig",
    "HandSimulator",
    "ObjectConfig",
    "PhysicsConfig",
    "SimConfig",
]
