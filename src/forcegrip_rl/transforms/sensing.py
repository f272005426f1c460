"""Geometry observations of the object: voxel grids and closest-point vectors (Warp kernels)."""

from __future__ import annotations

import torch
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Transform

from forcegrip_rl.sensors import ClosestPointSensor, ObjectGeometry, VoxelSensor
from forcegrip_rl.transforms.common import reset_mask

__all__ = ["SurfaceSensors", "VoxelSensors"]


SIM_KEYS = [("sim", "body_q"), ("sim", "object_type"), ("sim", "object_size"), ("sim", "object_pose")]
"""What the geometry sensors read: the base env's body poses and object geometry (world frame)."""


class _SimSensor(Transform):
    """Shared plumbing: sensors run on the body poses and objects of the base env's ``SIM_KEYS``
    entries after reset and step (Warp views of those tensors, no copy). ``mesh_id``: the base
    env's ``mesh_id`` (0 without a mesh object)."""

    def __init__(self, out_keys, mesh_id: int):
        super().__init__(in_keys=list(SIM_KEYS), out_keys=out_keys)
        self.mesh_id = mesh_id

    def _sim_inputs(self, td):
        body_q, obj_type, size, pose = (td.get(k) for k in SIM_KEYS)
        return body_q, ObjectGeometry.from_torch(obj_type, size, pose, self.mesh_id)

    def _call(self, next_tensordict):
        return self._write(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        # a partial reset senses only the reset worlds: the others keep their step observation
        # (TorchRL takes only the reset worlds' entries from the reset tensordict)
        return self._write(tensordict_reset, reset_mask(tensordict, tensordict_reset))


class VoxelSensors(_SimSensor):
    """Writes ("obs", "gvs") (N, 9, 5, 10) and ("obs", "lvs") (N, 2160): occupancy clamp(1 - d/r, 0, 1)
    of the global voxel sensor on the wrist (2 cm cells) and of the 17 local sensors on palm and
    phalanges (0.5 cm cells), in the spec's flattening order."""

    def __init__(self, spec, num_envs: int, device, mesh_id: int = 0):
        super().__init__([("obs", "gvs"), ("obs", "lvs")], mesh_id)
        self.gvs_shape = tuple(spec.gvs_shape)
        self.gvs = VoxelSensor.gvs(spec, num_envs, device)
        self.lvs = VoxelSensor.lvs(spec, num_envs, device)

    def _write(self, td, worlds=None):
        body_q, objects = self._sim_inputs(td)
        n = td.batch_size[0]
        gvs, lvs = self.gvs(body_q, objects, worlds), self.lvs(body_q, objects, worlds)
        td.set(("obs", "gvs"), torch.nan_to_num(gvs, nan=0.0).view(n, *self.gvs_shape))
        td.set(("obs", "lvs"), torch.nan_to_num(lvs, nan=0.0))
        return td

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n, dev = observation_spec.shape, observation_spec.device
        observation_spec[("obs", "gvs")] = Bounded(
            0.0, 1.0, shape=(*n, *self.gvs_shape), dtype=torch.float32, device=dev
        )
        observation_spec[("obs", "lvs")] = Bounded(
            0.0, 1.0, shape=(*n, self.lvs.occupancy.shape[1]), dtype=torch.float32, device=dev
        )
        return observation_spec


class SurfaceSensors(_SimSensor):
    """Writes "closest" (N, 69): closest point on the object minus each of the 23 sense points
    (wrist, 17 joints, 5 tips), wrist frame [m] (0 inside the object); "normals" (N, 69): outward
    surface normal there (wrist frame); "closest_dist" (N, 23) [m]."""

    def __init__(self, spec, num_envs: int, device, mesh_id: int = 0):
        super().__init__(["closest", "normals", "closest_dist"], mesh_id)
        self.sensor = ClosestPointSensor.sense_points(spec, num_envs, device)
        self.num_points = len(spec.sense_body)

    def _write(self, td, worlds=None):
        body_q, objects = self._sim_inputs(td)
        vec, normal, dist = self.sensor(body_q, objects, worlds)
        n = td.batch_size[0]
        td.set("closest", torch.nan_to_num(vec.reshape(n, -1), nan=0.0))
        td.set("normals", torch.nan_to_num(normal.reshape(n, -1), nan=0.0))
        td.set("closest_dist", torch.nan_to_num(dist, nan=0.0))
        return td

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n, dev = observation_spec.shape, observation_spec.device
        p = self.num_points
        observation_spec["closest"] = Unbounded(shape=(*n, 3 * p), dtype=torch.float32, device=dev)
        observation_spec["normals"] = Bounded(-1.0, 1.0, shape=(*n, 3 * p), dtype=torch.float32, device=dev)
        observation_spec["closest_dist"] = Unbounded(shape=(*n, p), dtype=torch.float32, device=dev)
        return observation_spec
