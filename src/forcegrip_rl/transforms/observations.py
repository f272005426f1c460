"""The flat 3023-value ForceGrip observation (spec order and frames), for export and for the
Unity policy's layout."""

from __future__ import annotations

import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["FLAT_LAYOUT", "FlatObservation"]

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

    def _flat(self, td):
        n = td.batch_size[0]
        parts = []
        for key, size, vec3 in FLAT_LAYOUT:
            x = td.get(key).reshape(n, size)
            if self.frame == "unity":
                if vec3:  # in-place sign flip on a copy: no host-to-device constant per call
                    x = x.view(n, -1, 3).clone()
                    x[..., 0] *= -1.0
                elif key == ("obs", "hand"):  # positions (66) and link velocities (51) are 3-vectors
                    x = x.clone()
                    x[:, 0:66:3] *= -1.0
                    x[:, 89:140:3] *= -1.0
            parts.append(x.reshape(n, size))
        td.set("observation_flat", torch.cat(parts, dim=1))
        return td

    def _call(self, next_tensordict):
        return self._flat(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._flat(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n = observation_spec.shape
        total = sum(s for _, s, _ in FLAT_LAYOUT)
        observation_spec["observation_flat"] = Unbounded(
            shape=(*n, total), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec
