"""`EnvConfig`: every setting of the ForceGrip RL environment (trigger, wrist, rewards, episode,
curriculum) plus simulator overrides. Unknown keys and bad values raise clear errors."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from forcegrip_rl.curriculum import CURRICULA

__all__ = ["CAN_SIZE", "EnvConfig", "dataclass_from_dict"]

CAN_SIZE = (0.033, 0.033, 0.061)
"""A 330 ml beverage can as a cylinder: radius 3.3 cm, half-height 6.1 cm [m]."""


@dataclass
class EnvConfig:
    """ForceGrip environment settings (defaults: the paper / the demo's UnityEnvTrainConfig)."""

    curriculum: str = "C1"
    """Curriculum C1..C6 (see forcegrip_rl.curriculum)."""
    schedule: tuple[int, int] = (1200, 400)
    """Epochs of phase 1 and phase 2 (paper: 1200, 400); phase 3 runs until the end."""
    episode_length: int = 90
    """Decisions per episode (3 s at 30 Hz)."""
    termination_distance: float = 0.1
    """Terminate when the object drifts this far from its spawn position in the wrist frame [m]."""
    f_max: float = 10.0
    """Grip force at full trigger [kgf]."""
    force_reward_coef: float = 1.0
    """r_f = exp(-coef * (grip - target)^2), kgf."""
    proximity_reward: bool = True
    """Add the proximity reward (False: the PR-off ablation; the term is still logged)."""
    proximity_coef: float = 0.07
    """r_p = sum_j w_j exp(-coef * |c_j|^2), c_j in cm."""
    trigger_history: int = 6
    """Decisions of trigger history in the observation and the force target."""
    trigger_freq_range: tuple[float, float] = (1.0 / 12.0, 0.5)
    """Trigger sinusoid frequency range [Hz]."""
    trigger_amp_range: tuple[float, float] = (0.0, 2.0)
    trigger_offset_range: tuple[float, float] = (-1.0, 1.0)
    trigger_noise_std: float = 0.05
    trigger_noise_clip: float = 0.1
    wrist_max_lin_acc: float = 2.0
    """Wrist movement: largest random linear acceleration [m/s^2]."""
    wrist_max_ang_acc_deg: float = 360.0
    """Wrist movement: largest random angular acceleration [deg/s^2]."""
    object_shape: str = "random"
    """"random" (sphere/box/cylinder, the training distribution) or "can" (an upright beverage can,
    for the can-squeeze evaluation)."""
    trigger_levels: tuple[float, ...] | None = None
    """If set, env i holds the trigger constant at trigger_levels[i % len] (evaluation)."""
    flat_observation: bool = False
    """Also write "observation_flat" (N, 3023) in the spec's order."""
    flat_frame: str = "ovr"
    """Frame of the flat observation: "ovr" or "unity" (x negated, the released Unity policy's)."""
    sim: dict = field(default_factory=dict)
    """Overrides of forcegrip_rl.sim.SimConfig fields (e.g. {"contacts_per_world": 96}); "hand" and
    "object" may hold dicts of HandConfig / ObjectConfig fields."""

    def __post_init__(self):
        if self.curriculum not in CURRICULA:
            raise ValueError(f"EnvConfig.curriculum: unknown {self.curriculum!r}; choose from {sorted(CURRICULA)}")
        if self.object_shape not in ("random", "can"):
            raise ValueError(f"EnvConfig.object_shape must be 'random' or 'can', got {self.object_shape!r}")
        if self.episode_length < 1 or self.trigger_history < 1:
            raise ValueError("EnvConfig.episode_length and trigger_history must be >= 1")
        if self.f_max <= 0.0 or self.termination_distance <= 0.0:
            raise ValueError("EnvConfig.f_max and termination_distance must be > 0")
        if self.trigger_levels is not None:
            levels = tuple(float(u) for u in self.trigger_levels)
            if not levels or any(not (0.0 <= u <= 1.0) for u in levels):
                raise ValueError(f"EnvConfig.trigger_levels must be values in [0, 1], got {self.trigger_levels}")
            self.trigger_levels = levels
        self.schedule = tuple(int(s) for s in self.schedule)

    @classmethod
    def from_dict(cls, d: dict) -> EnvConfig:
        """Build from a dict, rejecting unknown keys with the list of valid ones."""
        return dataclass_from_dict(cls, d, "EnvConfig")


def dataclass_from_dict(cls, d: dict, where: str):
    """``cls(**d)``, but unknown keys raise a ValueError naming ``where`` and the valid keys."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(names)}")
    return cls(**d)
