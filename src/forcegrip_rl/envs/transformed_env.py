"""`ForceGripTransformedEnv`: the base env + transform chain, with its declared parts (config,
curriculum, trigger, wrist motion, decision period, random state) and partial resets that never
wait for the GPU.

TorchRL's ``step_and_maybe_reset`` asks the host three questions per decision about device
tensors: is any world done (``done.any()``), is any reset world still done after the reset, and
is every world being reset (``_reset.all()``). Each answer is a host synchronization, so the CPU
stops queueing work while the GPU runs the physics, and the reset's few hundred small launches
then run with the GPU idle. Here every decision runs the reset with the done mask as ``_reset``
(all False is a valid mask: every write of the base env and of the transforms is masked, the
geometry sensors skip worlds that are not reset) and merges it into the step's data with one
masked ``where``, without reading anything back. With thousands of worlds some world ends its
episode at almost every decision anyway.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

__all__ = ["ForceGripTransformedEnv"]


class ForceGripTransformedEnv(TransformedEnv):
    """A ``TransformedEnv`` over :class:`~forcegrip_rl.envs.ForceGripEnv` whose
    ``step_and_maybe_reset`` is free of host synchronization (see the module docstring).

    Built by :func:`~forcegrip_rl.envs.make_env`, which hands it the parts its users address:
    :attr:`config`, :attr:`curriculum`, :attr:`trigger`, :attr:`wrist` (plus :attr:`decision_dt`,
    :meth:`get_rng_state` / :meth:`set_rng_state`).

    ``reset()`` without a ``"_reset"`` entry is TorchRL's own full reset. The base env guarantees
    ``done`` is False after a reset (tested), so TorchRL's after-reset check is skipped.
    """

    def __init__(self, base_env, transform, *, config, curriculum, trigger, wrist):
        super().__init__(base_env, transform)
        # kept out of nn.Module's registry: trigger and wrist are already children of the transform
        self.__dict__.update(_config=config, _curriculum=curriculum, _trigger=trigger, _wrist=wrist)

    @property
    def config(self):
        """The :class:`~forcegrip_rl.envs.EnvConfig` this env was built from (its ``num_envs``
        resolved to the batch size)."""
        return self.__dict__["_config"]

    @property
    def curriculum(self):
        """The :class:`~forcegrip_rl.curriculum.Curriculum`: ``advance(epoch)`` switches phases."""
        return self.__dict__["_curriculum"]

    @property
    def trigger(self):
        """The :class:`~forcegrip_rl.transforms.TriggerSignal` of the chain (its ``fixed_levels``
        are what a live viewer's slider writes)."""
        return self.__dict__["_trigger"]

    @property
    def wrist(self):
        """The :class:`~forcegrip_rl.transforms.WristMotion` of the chain."""
        return self.__dict__["_wrist"]

    @property
    def decision_dt(self) -> float:
        """Seconds per decision (``substeps`` physics steps: 1/30 s by default)."""
        return self.base_env.sim.cfg.decision_dt

    def get_rng_state(self) -> torch.Tensor:
        """State of the one generator the simulator and every transform draw from."""
        return self.base_env.get_rng_state()

    def set_rng_state(self, state: torch.Tensor) -> bool:
        """Restore ``state``; True when exact (see :meth:`ForceGripEnv.set_rng_state`)."""
        return self.base_env.set_rng_state(state)

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("_reset", tensordict.get("done").clone())
        return self.reset(tensordict, select_reset_only=True)

    def _reset_proc_data(self, tensordict, tensordict_reset):
        if tensordict is None or "_reset" not in tensordict.keys():
            return super()._reset_proc_data(tensordict, tensordict_reset)
        reset = tensordict.pop("_reset").reshape(tensordict.shape)
        fresh = tensordict_reset.exclude("_reset")
        written = set(fresh.keys(True, True))
        for key in tensordict.keys(True, True):
            if key not in written:  # e.g. the last action: kept (TorchRL would zero it, via a host copy)
                fresh.set(key, tensordict.get(key))
        return tensordict.where(~reset, other=fresh, out=tensordict, pad=0, update_batch_size=True)
