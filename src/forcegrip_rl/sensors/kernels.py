"""Batched closest-point and voxel-occupancy sensors: Warp kernels and thin torch-facing wrappers.

One target object per world (N worlds), described by :class:`ObjectGeometry`. Query points and
voxel cells are fixed in hand bodies: ``body_q`` is a Warp ``array2d`` of ``wp.transform`` with
shape (N, B), world frame, body 0 of each world being the wrist; a torch tensor (N, B, 7) float32
(``p``, then ``q`` as xyzw) is accepted and viewed without a copy.

Outputs are preallocated at construction and overwritten by every call; the returned torch
tensors are zero-copy views of them (clone to keep a value). Kernels launch on the current Warp
stream of the sensor's device, without host synchronisation: run the simulator and the sensors on
the same stream (e.g. inside ``wp.ScopedStream(wp.stream_from_torch())``) so they stay ordered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from forcegrip_rl.sensors.geometry import object_bound_radius, object_surface

wp.set_module_options({"enable_backward": False})  # forward-only sensors

__all__ = [
    "MESH_MAX_DIST",
    "ClosestPointSensor",
    "ObjectGeometry",
    "VoxelSensor",
    "closest_point_kernel",
    "voxel_occupancy_kernel",
]

MESH_MAX_DIST = 1.0
"""Mesh search radius [m]. A mesh with no face this close reads as distance ``MESH_MAX_DIST``,
zero ``vec`` and ``normal`` (closest-point sensor) and occupancy 0. Primitives are unbounded."""


@wp.func
def _query_in_object(
    body_q: wp.array2d(dtype=wp.transform),
    obj_pose: wp.array(dtype=wp.transform),
    w: int,
    body: wp.int32,
    offset: wp.vec3,
):
    """A point fixed in body ``body`` of world ``w`` at ``offset`` [m], in the object frame."""
    p_world = wp.transform_point(body_q[w, body], offset)
    return wp.transform_point(wp.transform_inverse(obj_pose[w]), p_world)


@wp.kernel
def closest_point_kernel(
    body_q: wp.array2d(dtype=wp.transform),
    obj_type: wp.array(dtype=wp.int32),
    obj_size: wp.array(dtype=wp.vec3),
    obj_pose: wp.array(dtype=wp.transform),
    mesh_id: wp.uint64,
    max_dist: float,
    active: wp.array(dtype=wp.uint8),
    point_body: wp.array(dtype=wp.int32),
    point_offset: wp.array(dtype=wp.vec3),
    vec: wp.array2d(dtype=wp.vec3),
    normal: wp.array2d(dtype=wp.vec3),
    dist: wp.array2d(dtype=float),
):
    """Per (world, point): closest point of the solid object minus the query point (0 inside) and
    the outward normal at the nearest surface point, both rotated into the wrist frame [m]; the
    distance to the object [m] (>= 0, 0 inside). Worlds with ``active[w] == 0`` keep their previous
    outputs. Launch dim (N, P)."""
    w, i = wp.tid()
    if active[w] == wp.uint8(0):
        return
    p = _query_in_object(body_q, obj_pose, w, point_body[i], point_offset[i])
    hit = object_surface(p, obj_type[w], obj_size[w], mesh_id, max_dist)
    wrist_rot = wp.transform_get_rotation(body_q[w, 0])
    obj_to_wrist = wp.quat_inverse(wrist_rot) * wp.transform_get_rotation(obj_pose[w])
    v = wp.where(hit.sdf > 0.0, hit.point - p, wp.vec3(0.0))
    vec[w, i] = wp.quat_rotate(obj_to_wrist, v)
    normal[w, i] = wp.quat_rotate(obj_to_wrist, hit.normal)
    dist[w, i] = wp.max(hit.sdf, 0.0)


@wp.kernel
def voxel_occupancy_kernel(
    body_q: wp.array2d(dtype=wp.transform),
    obj_type: wp.array(dtype=wp.int32),
    obj_size: wp.array(dtype=wp.vec3),
    obj_pose: wp.array(dtype=wp.transform),
    mesh_id: wp.uint64,
    max_dist: float,
    active: wp.array(dtype=wp.uint8),
    cell_body: wp.array(dtype=wp.int32),
    cell_offset: wp.array(dtype=wp.vec3),
    cell_range: wp.array(dtype=float),
    occupancy: wp.array2d(dtype=float),
):
    """Per (world, cell): clamp(1 - d / r, 0, 1), d the distance [m] from the cell centre to the
    object (0 inside), r the cell's occupancy range [m]. Worlds with ``active[w] == 0`` keep their
    previous values. Launch dim (N, C)."""
    w, c = wp.tid()
    if active[w] == wp.uint8(0):
        return
    p = _query_in_object(body_q, obj_pose, w, cell_body[c], cell_offset[c])
    bound = object_bound_radius(obj_type[w], obj_size[w])
    if bound >= 0.0 and wp.length(p) - bound >= cell_range[c]:
        occupancy[w, c] = 0.0  # the object is at least r away (bounding sphere): no surface query
        return
    hit = object_surface(p, obj_type[w], obj_size[w], mesh_id, max_dist)
    occupancy[w, c] = wp.clamp(1.0 - wp.max(hit.sdf, 0.0) / cell_range[c], 0.0, 1.0)


def _as_warp(x, dtype):
    """A torch tensor viewed as a Warp array of ``dtype`` (no copy); Warp arrays pass through."""
    return wp.from_torch(x, dtype=dtype) if isinstance(x, torch.Tensor) else x


def _active(worlds: torch.Tensor | None, all_worlds: wp.array) -> wp.array:
    """The (N,) uint8 world selection of a sensor call: ``worlds`` (N,) bool viewed without a copy,
    or every world when None."""
    if worlds is None:
        return all_worlds
    return wp.from_torch(worlds.reshape(-1).view(torch.uint8), dtype=wp.uint8)


def _table(x, np_dtype, wp_dtype, n, device):
    """A constant per-point table, a scalar broadcast to n rows, copied to the device once."""
    x = np.asarray(x, dtype=np_dtype)
    return wp.array(np.broadcast_to(x, (n,) + x.shape[1:]), dtype=wp_dtype, device=device)


@dataclass
class ObjectGeometry:
    """The target object of each of N worlds, all on the sensors' device.

    Build it once and update its arrays in place (the sensors read them at every call); torch
    tensors given to :meth:`from_torch` stay shared, so writing into them updates the object.

    Attributes:
        obj_type: (N,) int32, ``geometry.OBJ_*``: 0 ellipsoid, 1 box, 2 cylinder (local z), 3 mesh.
        size: (N,) vec3 [m]: semi-axes (ellipsoid), half-extents (box), (radius, -, half-height)
            (cylinder); ignored for meshes.
        pose: (N,) transform, object frame in the world frame.
        mesh_id: ``wp.Mesh.id`` of the one mesh (object frame, metres) shared by every mesh world;
            0 when no world uses a mesh. The caller keeps the ``wp.Mesh`` alive.
    """

    obj_type: wp.array
    size: wp.array
    pose: wp.array
    mesh_id: int = 0

    @classmethod
    def from_torch(cls, obj_type: torch.Tensor, size: torch.Tensor, pose: torch.Tensor, mesh_id: int = 0):
        """Zero-copy views of (N,) int32, (N, 3) float32 [m] and (N, 7) float32 (p, q xyzw) tensors."""
        return cls(_as_warp(obj_type, wp.int32), _as_warp(size, wp.vec3), _as_warp(pose, wp.transform), mesh_id)


class ClosestPointSensor:
    """Closest-point vectors, surface normals and distances from P points fixed in hand bodies.

    Args:
        point_body: (P,) body index of each query point.
        point_offset: (P, 3) query point in that body's frame [m].
        num_worlds: N.
        device: Warp device of every input and output.
        max_dist: mesh search radius [m] (see ``MESH_MAX_DIST``).

    Attributes (torch views, overwritten by each call):
        vec: (N, P, 3) float32, closest point on the object minus the query point, wrist frame
            (rotation only) [m]; 0 for a point inside the object (Unity ``Collider.ClosestPoint``).
        normal: (N, P, 3) float32, outward unit normal at the nearest surface point, wrist frame.
        dist: (N, P) float32, distance to the object [m], 0 inside.
    """

    def __init__(self, point_body, point_offset, num_worlds: int, device="cpu", max_dist: float = MESH_MAX_DIST):
        self.device = wp.get_device(device)
        self.max_dist = float(max_dist)
        num_points = len(point_offset)
        self.point_body = _table(point_body, np.int32, wp.int32, num_points, self.device)
        self.point_offset = _table(point_offset, np.float32, wp.vec3, num_points, self.device)
        shape = (num_worlds, num_points)
        self._vec = wp.zeros(shape, dtype=wp.vec3, device=self.device)
        self._normal = wp.zeros(shape, dtype=wp.vec3, device=self.device)
        self._dist = wp.zeros(shape, dtype=float, device=self.device)
        self.vec, self.normal, self.dist = (wp.to_torch(a) for a in (self._vec, self._normal, self._dist))
        self._all = wp.ones(num_worlds, dtype=wp.uint8, device=self.device)

    @classmethod
    def sense_points(cls, spec, num_worlds: int, device="cpu", **kwargs):
        """The 23 ForceGrip sense points (wrist, 17 joints, 5 tips) of a ``HandSpec``."""
        return cls(spec.sense_body, spec.sense_offset, num_worlds, device, **kwargs)

    def __call__(
        self, body_q, objects: ObjectGeometry, worlds: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Update and return ``(vec, normal, dist)`` for body poses ``body_q`` (N, B) and ``objects``;
        only the worlds where ``worlds`` (N,) bool is True when given (others keep their values)."""
        wp.launch(
            closest_point_kernel,
            dim=self._dist.shape,
            inputs=[
                _as_warp(body_q, wp.transform),
                objects.obj_type,
                objects.size,
                objects.pose,
                wp.uint64(objects.mesh_id),
                self.max_dist,
                _active(worlds, self._all),
                self.point_body,
                self.point_offset,
            ],
            outputs=[self._vec, self._normal, self._dist],
            device=self.device,
        )
        return self.vec, self.normal, self.dist


class VoxelSensor:
    """Occupancy clamp(1 - d / r, 0, 1) of C voxel cells fixed in hand bodies.

    Args:
        cell_body: (C,) body index of each cell.
        cell_offset: (C, 3) cell centre in that body's frame [m].
        cell_range: (C,) or scalar occupancy range r [m] (half the cell diagonal).
        num_worlds: N.
        device: Warp device of every input and output.
        max_dist: mesh search radius [m] (see ``MESH_MAX_DIST``); must exceed every r.

    Attributes:
        occupancy: (N, C) float32 torch view in [0, 1], overwritten by each call.
    """

    def __init__(
        self,
        cell_body,
        cell_offset,
        cell_range,
        num_worlds: int,
        device="cpu",
        max_dist: float = MESH_MAX_DIST,
    ):
        self.device = wp.get_device(device)
        self.max_dist = float(max_dist)
        num_cells = len(cell_offset)
        self.cell_body = _table(cell_body, np.int32, wp.int32, num_cells, self.device)
        self.cell_offset = _table(cell_offset, np.float32, wp.vec3, num_cells, self.device)
        self.cell_range = _table(cell_range, np.float32, float, num_cells, self.device)
        self._occupancy = wp.zeros((num_worlds, num_cells), dtype=float, device=self.device)
        self.occupancy = wp.to_torch(self._occupancy)
        self._all = wp.ones(num_worlds, dtype=wp.uint8, device=self.device)

    @classmethod
    def gvs(cls, spec, num_worlds: int, device="cpu", **kwargs):
        """ForceGrip's global voxel sensor (450 cells on the wrist) of a ``HandSpec``."""
        return cls(0, spec.gvs_cells, spec.gvs_range, num_worlds, device, **kwargs)

    @classmethod
    def lvs(cls, spec, num_worlds: int, device="cpu", **kwargs):
        """ForceGrip's 17 local voxel sensors (2160 cells, concatenated) of a ``HandSpec``."""
        return cls(spec.lvs_cell_body, spec.lvs_cells, spec.lvs_cell_range, num_worlds, device, **kwargs)

    def __call__(self, body_q, objects: ObjectGeometry, worlds: torch.Tensor | None = None) -> torch.Tensor:
        """Update and return ``occupancy`` (N, C) for body poses ``body_q`` (N, B) and ``objects``;
        only the worlds where ``worlds`` (N,) bool is True when given (others keep their values)."""
        wp.launch(
            voxel_occupancy_kernel,
            dim=self._occupancy.shape,
            inputs=[
                _as_warp(body_q, wp.transform),
                objects.obj_type,
                objects.size,
                objects.pose,
                wp.uint64(objects.mesh_id),
                self.max_dist,
                _active(worlds, self._all),
                self.cell_body,
                self.cell_offset,
                self.cell_range,
            ],
            outputs=[self._occupancy],
            device=self.device,
        )
        return self.occupancy
