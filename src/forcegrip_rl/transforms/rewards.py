"""ForceGrip's reward terms (FORCEGRIP.md, Reward): force tracking and proximity."""

from __future__ import annotations

import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["ForceReward", "ProximityReward", "force_reward", "proximity_reward"]


def force_reward(grip_kgf: torch.Tensor, trigger_history: torch.Tensor, f_max: float, coef: float = 1.0):
    """r_f = exp(-coef * (grip - f_target)^2), f_target = f_max * mean(trigger_history) [kgf].
    Returns (r_f, f_target), shapes (N, 1)."""
    target = f_max * trigger_history.mean(dim=-1, keepdim=True)
    return torch.exp(-coef * (grip_kgf - target) ** 2), target


def proximity_reward(closest: torch.Tensor, weights: torch.Tensor, coef: float = 0.07) -> torch.Tensor:
    """r_p = sum_j w_j exp(-coef |c_j|^2), c_j (N, 3P) closest-point vectors [m] taken in cm. (N, 1)."""
    c_cm = closest.view(closest.shape[0], -1, 3) * 100.0
    return (weights * torch.exp(-coef * (c_cm**2).sum(-1))).sum(-1, keepdim=True)


class _RewardTerm(Transform):
    """A reward term: reads ``in_keys``, adds its value to "reward" when ``enabled`` and logs it
    as ``("stats", stat_key)`` (with ``extra_stats``, other ("stats", *) entries it writes)."""

    def __init__(self, stat_key: str, enabled: bool, in_keys, extra_stats=()):
        super().__init__(in_keys=in_keys, out_keys=["reward", *(("stats", k) for k in (stat_key, *extra_stats))])
        self.stat_key = stat_key
        self.enabled = enabled

    def _add(self, next_tensordict, term):
        next_tensordict.set(("stats", self.stat_key), term)
        if self.enabled:
            next_tensordict.set("reward", next_tensordict.get("reward") + term)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        n = tensordict_reset.batch_size[0]
        tensordict_reset.set(("stats", self.stat_key), torch.zeros(n, 1, device=tensordict_reset.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n, dev = observation_spec.shape, observation_spec.device
        observation_spec[("stats", self.stat_key)] = Unbounded(shape=(*n, 1), dtype=torch.float32, device=dev)
        return observation_spec


class ForceReward(_RewardTerm):
    """Adds r_f to "reward" from the new "grip_kgf"; the target uses the "trigger_history" the agent
    observed when it acted. Logs ("stats", "force_reward"), ("stats", "target_kgf"), ("stats",
    "grip_kgf"), ("stats", "trigger") (the trigger it acted on)."""

    EXTRA_STATS = ("target_kgf", "grip_kgf", "trigger")

    def __init__(self, f_max: float = 10.0, coef: float = 1.0, enabled: bool = True):
        if f_max <= 0.0 or coef <= 0.0:
            raise ValueError("ForceReward: f_max and coef must be > 0")
        super().__init__("force_reward", enabled, ["grip_kgf", "trigger_history", "trigger"], self.EXTRA_STATS)
        self.f_max, self.coef = float(f_max), float(coef)

    def _step(self, tensordict, next_tensordict):
        r, target = force_reward(
            next_tensordict.get("grip_kgf"), tensordict.get("trigger_history"), self.f_max, self.coef
        )
        next_tensordict.set(("stats", "target_kgf"), target)
        next_tensordict.set(("stats", "grip_kgf"), next_tensordict.get("grip_kgf").clone())
        next_tensordict.set(("stats", "trigger"), tensordict.get("trigger").clone())
        return self._add(next_tensordict, r)

    def _reset(self, tensordict, tensordict_reset):
        tensordict_reset = super()._reset(tensordict, tensordict_reset)
        for k in self.EXTRA_STATS:
            tensordict_reset.set(("stats", k), torch.zeros_like(tensordict_reset.get(("stats", self.stat_key))))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec = super().transform_observation_spec(observation_spec)
        n, dev = observation_spec.shape, observation_spec.device
        for k in self.EXTRA_STATS:
            observation_spec[("stats", k)] = Unbounded(shape=(*n, 1), dtype=torch.float32, device=dev)
        return observation_spec


class ProximityReward(_RewardTerm):
    """Adds r_p (from "closest") to "reward" when ``enabled`` (PR-off ablation: disabled, still logged
    as ("stats", "proximity_reward"))."""

    def __init__(self, weights, coef: float = 0.07, enabled: bool = True):
        super().__init__("proximity_reward", enabled, ["closest"])
        self.register_buffer("weights", torch.as_tensor(weights, dtype=torch.float32))
        self.coef = float(coef)

    def _step(self, tensordict, next_tensordict):
        return self._add(next_tensordict, proximity_reward(next_tensordict.get("closest"), self.weights, self.coef))
