"""`EnvConfig`: every setting of the ForceGrip RL environment (worlds, trigger, wrist, rewards,
episode, curriculum) and its physics (``sim``: a :class:`~forcegrip_rl.sim.PhysicsConfig` with its
``hand`` and ``object`` groups). :meth:`EnvConfig.from_dict` is the one loader (shared with the
recipe config): unknown keys and bad values raise a one-line :class:`~forcegrip_rl.config_loader.ConfigError`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from forcegrip_rl.config_loader import from_dict
from forcegrip_rl.curriculum import CURRICULA
from forcegrip_rl.sim import PhysicsConfig

__all__ = ["CAN_SIZE", "DECISION_HZ", "EPISODE_DECISIONS", "EnvConfig"]

CAN_SIZE = (0.033, 0.033, 0.061)
"""A 330 ml beverage can as a cylinder: radius 3.3 cm, half-height 6.1 cm [m]."""
DECISION_HZ = 1.0 / PhysicsConfig().decision_dt
"""Decisions per second of the default physics (4 physics steps of 1/120 s: 30 Hz); an env's own
rate is ``env.decision_dt``."""
EPISODE_DECISIONS = 90
"""Decisions per episode by default (3 s at 30 Hz): ``EnvConfig.episode_length``."""


@dataclass
class EnvConfig:
    """ForceGrip environment settings (defaults: the paper / the demo's UnityEnvTrainConfig)."""

    num_envs: int = 0
    """Parallel worlds (the batch size); 0 = the device default of the training recipe
    (``forcegrip_rl.recipes.config.DEVICE_DEFAULTS``); ``make_env``'s ``num_envs`` argument wins."""
    curriculum: str = "C1"
    """Curriculum C1..C6 (see forcegrip_rl.curriculum)."""
    schedule: tuple[int, int] = (1200, 400)
    """Epochs of phase 1 and phase 2 (paper: 1200, 400); phase 3 runs until the end."""
    episode_length: int = EPISODE_DECISIONS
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
    """Trigger sinusoid amplitude range."""
    trigger_offset_range: tuple[float, float] = (-1.0, 1.0)
    """Trigger sinusoid offset range (the value is clipped to [0, 1])."""
    trigger_noise_std: float = 0.05
    """Standard deviation of the per-decision trigger noise."""
    trigger_noise_clip: float = 0.1
    """The trigger noise is clipped to +- this."""
    wrist_max_lin_acc: float = 2.0
    """Wrist movement: largest random linear acceleration [m/s^2]."""
    wrist_max_ang_acc_deg: float = 360.0
    """Wrist movement: largest random angular acceleration [deg/s^2]."""
    object_shape: str = "random"
    """"random" (sphere/box/cylinder, the training distribution) or "can" (an upright beverage can,
    for the can-squeeze evaluation)."""
    trigger_levels: tuple[float, ...] | None = None
    """If set, env i holds the trigger constant at trigger_levels[i % len] (evaluation)."""
    trigger_track: tuple[float, ...] | None = None
    """If set, a scripted trigger (play): every env's trigger at the t-th decision after the last
    full reset is trigger_track[t] (the last value after the end), one track for all envs like one
    user's trigger, whether a world restarted its episode or not. Excludes ``trigger_levels``."""
    wrist_motion: bool | None = None
    """None: the wrist moves as the curriculum's phase says; True / False: always / never (play)."""
    flat_observation: bool = False
    """Also write "observation_flat" (N, 3023) in the spec's order."""
    flat_frame: str = "ovr"
    """Frame of the flat observation: "ovr" or "unity" (x negated, the released Unity policy's)."""
    sim: PhysicsConfig = field(default_factory=PhysicsConfig)
    """The physics of every world (``sim.hand``, ``sim.object`` its groups); the batch (worlds,
    device, seed) comes from ``num_envs`` and ``make_env``'s arguments."""

    def __post_init__(self):
        if isinstance(self.sim, Mapping):  # EnvConfig(sim={"hold_time": 1.0}): the same loader
            self.sim = from_dict(PhysicsConfig, self.sim, "EnvConfig.sim")
        if self.curriculum not in CURRICULA:
            raise ValueError(f"EnvConfig.curriculum: unknown {self.curriculum!r}; choose from {sorted(CURRICULA)}")
        if self.object_shape not in ("random", "can"):
            raise ValueError(f"EnvConfig.object_shape must be 'random' or 'can', got {self.object_shape!r}")
        if self.episode_length < 1 or self.trigger_history < 1:
            raise ValueError("EnvConfig.episode_length and trigger_history must be >= 1")
        if self.f_max <= 0.0 or self.termination_distance <= 0.0:
            raise ValueError("EnvConfig.f_max and termination_distance must be > 0")
        if self.num_envs < 0:
            raise ValueError(f"EnvConfig.num_envs must be >= 0, got {self.num_envs}")
        for name in ("trigger_levels", "trigger_track"):
            values = getattr(self, name)
            if values is not None:
                values = tuple(float(u) for u in values)
                if not values or any(not (0.0 <= u <= 1.0) for u in values):
                    raise ValueError(f"EnvConfig.{name} must be values in [0, 1], got {getattr(self, name)}")
                setattr(self, name, values)
        if self.trigger_levels is not None and self.trigger_track is not None:
            raise ValueError("EnvConfig.trigger_levels and trigger_track exclude each other")
        self.schedule = tuple(int(s) for s in self.schedule)

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: EnvConfig | None = None, where: str = "env") -> EnvConfig:
        """Build from a table (TOML, overrides, a saved config), on top of ``base`` when given;
        unknown keys and bad values raise a ConfigError naming them (and the valid keys)."""
        return from_dict(cls, values, where, base)
