"""Batched geometry sensors (Warp kernels, CPU and CUDA): closest points, normals, voxel occupancy.

``geometry`` holds the per-primitive signed-distance / nearest-point functions; ``kernels`` the
batched kernels over (world, point) and their preallocated torch-facing wrappers.
"""

from forcegrip_rl.sensors.geometry import OBJ_BOX, OBJ_CYLINDER, OBJ_ELLIPSOID, OBJ_MESH
from forcegrip_rl.sensors.kernels import MESH_MAX_DIST, ClosestPointSensor, ObjectGeometry, VoxelSensor

__all__ = [
    "MESH_MAX_DIST",
    "OBJ_BOX",
    "OBJ_CYLINDER",
    "OBJ_ELLIPSOID",
    "OBJ_MESH",
    "ClosestPointSensor",
    "ObjectGeometry",
    "VoxelSensor",
]
