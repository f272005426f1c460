"""Trigger transforms: the user's intent u in [0, 1] (target grip = f_max * u) and its history."""

from __future__ import annotations

import math

import torch
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from forcegrip_rl.transforms.common import is_full_reset, reset_mask

__all__ = ["TriggerHistory", "TriggerSignal"]


class TriggerSignal(Transform):
    """Writes "trigger" (N, 1): the trigger value u of the current decision.

    Constant mode (``varying=False``): u ~ U(0, 1) drawn per episode.
    Varying mode: u(t) = clip(offset + amp * sin(2 pi f t + phase) + noise, 0, 1) with per-episode
    f ~ U(freq_range) [Hz], amp ~ U(amp_range), offset ~ U(offset_range), phase ~ U(0, 2 pi) and
    per-decision noise ~ N(0, noise_std^2) clipped to +-noise_clip; t [s] since the episode start.
    ``fixed_levels`` (N,) overrides both (evaluation: the trigger held at given levels; a live
    viewer writes it). ``track`` (T,) overrides all (a scripted trigger, play): every env's value at
    the t-th decision since the last full reset is ``track[min(t, T - 1)]``, whether its episode
    restarted meanwhile or not (one user's trigger for all hands).
    Parameters are drawn for every env at each reset and applied to the reset ones only, from the
    base env's generator.
    """

    def __init__(
        self,
        decision_dt: float,
        varying: bool = False,
        freq_range: tuple[float, float] = (1.0 / 12.0, 0.5),
        amp_range: tuple[float, float] = (0.0, 2.0),
        offset_range: tuple[float, float] = (-1.0, 1.0),
        noise_std: float = 0.05,
        noise_clip: float = 0.1,
        fixed_levels: torch.Tensor | None = None,
        track: torch.Tensor | None = None,
    ):
        super().__init__(in_keys=[], out_keys=["trigger"])
        for name, (lo, hi) in (("freq_range", freq_range), ("amp_range", amp_range), ("offset_range", offset_range)):
            if not lo <= hi:
                raise ValueError(f"TriggerSignal.{name} must satisfy lo <= hi, got {(lo, hi)}")
        if noise_std < 0.0 or noise_clip < 0.0 or freq_range[0] < 0.0:
            raise ValueError("TriggerSignal: noise_std, noise_clip and frequencies must be >= 0")
        self.decision_dt = decision_dt
        self.varying = varying
        self.freq_range, self.amp_range, self.offset_range = freq_range, amp_range, offset_range
        self.noise_std, self.noise_clip = noise_std, noise_clip
        self.fixed_levels = fixed_levels
        self.track = track
        self._clock = 0  # decisions since the last full reset (a host int: no device read)
        self._params = None  # (N, 5): const, f, amp, offset, phase
        self._t = None  # (N,) decisions since reset

    @property
    def _gen(self) -> torch.Generator:
        return self.parent.base_env.generator

    def _uniform(self, n, rng, device):
        lo, hi = rng
        return lo + (hi - lo) * torch.rand(n, generator=self._gen, device=device)

    def _value(self, device) -> torch.Tensor:
        const, f, amp, off, ph = self._params.unbind(-1)
        n = const.shape[0]
        noise = torch.randn(n, generator=self._gen, device=device) * self.noise_std
        noise = noise.clamp(-self.noise_clip, self.noise_clip)
        if self.track is not None:
            u = self.track[min(self._clock, len(self.track) - 1)].to(device).expand(n)
        elif self.fixed_levels is not None:
            u = self.fixed_levels.to(device)
        elif self.varying:
            t = self._t * self.decision_dt
            u = (off + amp * torch.sin(2.0 * math.pi * f * t + ph) + noise).clamp(0.0, 1.0)
        else:
            u = const
        return u[:, None]

    def _reset(self, tensordict, tensordict_reset):
        n, dev = tensordict_reset.batch_size[0], tensordict_reset.device
        mask = reset_mask(tensordict, tensordict_reset)
        if is_full_reset(tensordict):
            self._clock = 0
        params = torch.stack(
            [
                torch.rand(n, generator=self._gen, device=dev),
                self._uniform(n, self.freq_range, dev),
                self._uniform(n, self.amp_range, dev),
                self._uniform(n, self.offset_range, dev),
                self._uniform(n, (0.0, 2.0 * math.pi), dev),
            ],
            -1,
        )
        if self._params is None or self._params.shape[0] != n:
            self._params, self._t = params, torch.zeros(n, device=dev)
        self._params = torch.where(mask[:, None], params, self._params)
        self._t = torch.where(mask, torch.zeros_like(self._t), self._t)
        u = self._value(dev)
        old = tensordict.get("trigger", None) if tensordict is not None else None
        tensordict_reset.set("trigger", u if old is None else torch.where(mask[:, None], u, old))
        return tensordict_reset

    def _step(self, tensordict, next_tensordict):
        self._t = self._t + 1.0
        self._clock += 1
        next_tensordict.set("trigger", self._value(next_tensordict.device))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n = observation_spec.shape
        observation_spec["trigger"] = Bounded(
            0.0, 1.0, shape=(*n, 1), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec


class TriggerHistory(Transform):
    """Writes "trigger_history" (N, length): the trigger of the current decision first, then the
    previous ``length - 1`` decisions (filled with the first value at reset)."""

    def __init__(self, length: int = 6):
        if length < 1:
            raise ValueError(f"TriggerHistory.length must be >= 1, got {length}")
        super().__init__(in_keys=["trigger"], out_keys=["trigger_history"])
        self.length = length

    def _reset(self, tensordict, tensordict_reset):
        mask = reset_mask(tensordict, tensordict_reset)[:, None]
        u = tensordict_reset.get("trigger")
        fresh = u.expand(-1, self.length)
        old = tensordict.get("trigger_history", None) if tensordict is not None else None
        tensordict_reset.set("trigger_history", fresh.clone() if old is None else torch.where(mask, fresh, old))
        return tensordict_reset

    def _step(self, tensordict, next_tensordict):
        prev = tensordict.get("trigger_history")
        u = next_tensordict.get("trigger")
        next_tensordict.set("trigger_history", torch.cat([u, prev[:, :-1]], dim=1))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n = observation_spec.shape
        observation_spec["trigger_history"] = Bounded(
            0.0, 1.0, shape=(*n, self.length), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec
