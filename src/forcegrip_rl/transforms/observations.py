"""The flat 3023-value ForceGrip observation (spec order and frames), for export and for the
Unity policy's layout."""

from __future__ import annotations

import itertools

import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["FLAT_LAYOUT", "FLAT_SIZE", "FLAT_SLICES", "OBJECT_PARTS", "TASK_PARTS", "FlatObservation", "unity_x_mask"]

FLAT_LAYOUT = (
    (("obs", "hand"), 186, False),  # positions (3-vectors: 66), then joint-space blocks
    ("gravity", 3, True),
    (("obs", "gvs"), 450, False),
    (("obs", "lvs"), 2160, False),
    ("closest", 69, True),
    ("normals", 69, True),
    ("contact_force", 57, True),
    ("trigger_history", 6, False),
    ("prev_action", 23, False),
)
"""(key, size, is a list of 3-vectors) in the order of meta_hand.json's observation_layout."""
_BOUNDS = (0, *itertools.accumulate(size for _, size, _ in FLAT_LAYOUT))
FLAT_SIZE = _BOUNDS[-1]  # 3023
FLAT_SLICES = {key: slice(a, b) for (key, _, _), a, b in zip(FLAT_LAYOUT, _BOUNDS, _BOUNDS[1:])}
"""Where each key's values lie in the flat observation."""
HAND_VEC3_SPANS = ((0, 66), (89, 140))
"""Spans of ("obs", "hand") that are 3-vectors: joint/tip positions and link velocities."""
OBJECT_PARTS = ("closest", "gravity", "normals")
"""The concatenation order of ("obs", "object") (141 values)."""
TASK_PARTS = ("contact_force", "prev_action", "trigger_history")
"""The concatenation order of ("obs", "task") (86 values)."""


def unity_x_mask(device=None) -> torch.Tensor:
    """(3023,) bool, True at the x component of every 3-vector of the flat observation: the values
    whose sign differs between our OVR wrist frame and the Unity policy's frame."""
    mask = torch.zeros(FLAT_SIZE, dtype=torch.bool)
    for key, _, vec3 in FLAT_LAYOUT:
        part = mask[FLAT_SLICES[key]]  # a view
        if vec3:
            part[0::3] = True
        elif key == ("obs", "hand"):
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
