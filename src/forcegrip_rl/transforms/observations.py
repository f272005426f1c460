"""The flat 3023-value ForceGrip observation (spec order and frames), for export and for the
Unity policy's layout."""

from __future__ import annotations

import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from forcegrip_rl.layout import FLAT_LAYOUT, FLAT_SIZE, FLAT_SLICES, HAND_VEC3_SPANS, OBS_KEYS

__all__ = ["FlatObservation", "unity_x_mask"]


def unity_x_mask(device=None) -> torch.Tensor:
    """(3023,) bool, True at the x component of every 3-vector of the flat observation: the values
    whose sign differs between our OVR wrist frame and the Unity policy's frame."""
    mask = torch.zeros(FLAT_SIZE, dtype=torch.bool)
    for key, _, vec3 in FLAT_LAYOUT:
        part = mask[FLAT_SLICES[key]]  # a view
        if vec3:
            part[0::3] = True
        elif key == OBS_KEYS["hand"]:
            for lo, hi in HAND_VEC3_SPANS:
                part[lo:hi:3] = True
    return mask.to(device)


class FlatObservation(Transform):
    """Writes "observation_flat" (N, 3023) in the spec's order. ``frame="ovr"`` keeps our OVR wrist
    frame; ``frame="unity"`` negates x of every 3-vector (positions, velocities, gravity, closest
    points, normals, forces), the frame of the released Unity policy. Voxel grids are already in
    the Unity flattening order (meta_hand.md section 6)."""

    def __init__(self, frame: str = "ovr"):
        if frame not in ("ovr", "unity"):
            raise ValueError(f"FlatObservation.frame must be 'ovr' or 'unity', got {frame!r}")
        super().__init__(in_keys=[k for k, _, _ in FLAT_LAYOUT], out_keys=["observation_flat"])
        self.frame = frame
        self._negate = None  # unity_x_mask on the env's device, made at the first call

    def _flat(self, td):
        n = td.batch_size[0]
        flat = torch.cat([td.get(key).reshape(n, size) for key, size, _ in FLAT_LAYOUT], dim=1)
        if self.frame == "unity":
            if self._negate is None or self._negate.device != flat.device:
                self._negate = unity_x_mask(flat.device)
            flat = torch.where(self._negate, -flat, flat)
        td.set("observation_flat", flat)
        return td

    def _call(self, next_tensordict):
        return self._flat(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._flat(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n = observation_spec.shape
        observation_spec["observation_flat"] = Unbounded(
            shape=(*n, FLAT_SIZE), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec
