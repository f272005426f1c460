"""Graspable objects: the primitive (and mesh) variants of the one object body per world, and their
per-episode randomisation (type, per-axis scale, rotation, offset in front of the palm).

Object frame conventions: every shape is centred at the body origin (= centre of mass).
Sizes (``size``, metres) per type:
- ``sphere`` (type 0): an ellipsoid with semi-axes ``size`` (a sphere scaled per axis is an ellipsoid);
- ``box`` (type 1): half-extents ``size``;
- ``cylinder`` (type 2): axis along local z, circular cross-section of radius ``size[0]``
  (= ``size[1]``) and half-height ``size[2]``. The two radial scales are tied (one radial draw):
  an elliptic cylinder would need a mesh, which MuJoCo cannot rescale per world at runtime;
- ``mesh`` (type 3): a fixed triangle mesh (evaluation on unseen shapes), ``size`` = its half AABB.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp

import newton
from forcegrip_rl.sim.rotations import quat_apply_inv

__all__ = [
    "OBJECT_TYPES",
    "ObjectConfig",
    "ObjectSampler",
    "add_object",
    "object_inertia",
    "random_quaternions",
    "support_extent",
]

OBJECT_TYPES = ("sphere", "box", "cylinder", "mesh")
"""Object type names; the index is the type id used in tensors and the variant index in Newton."""


@dataclass
class ObjectConfig:
    """Object randomisation (defaults: ForceGrip's UnityEnvTrainConfig, OVR wrist frame)."""

    types: tuple[str, ...] = ("sphere", "box", "cylinder")
    """Primitive types drawn uniformly per episode."""
    base_half_size: float = 0.03
    """Half size at scale 1 [m]: sphere radius, cube half-edge, cylinder radius and half-height.
    Not published; 3 cm makes the U(0.5, 1.5) range span 3-9 cm objects."""
    scale_range: tuple[float, float] = (0.5, 1.5)
    """Per-axis scale factor range (uniform)."""
    mass: float = 0.01
    """Object mass [kg] (light on purpose: heavy objects teach over-gripping)."""
    friction: float = 1.0
    """Coulomb friction of the object."""
    base_position: tuple[float, float, float] = (-0.08, -0.04, 0.01)
    """Object centre before the offset, wrist frame [m]: the demo's graspable-area centre."""
    offset_min: tuple[float, float, float] = (-0.01, -0.03, -0.03)
    """Lower corner of the random offset, wrist frame [m] (objectPositionOffsetRange, OVR frame)."""
    offset_max: tuple[float, float, float] = (0.02, 0.0, 0.03)
    """Upper corner of the random offset, wrist frame [m]."""
    random_rotation: bool = True
    """Draw a uniformly random object orientation each episode."""
    palm_clearance_y: float = -0.04
    """The object's highest point along wrist +y (towards the back of the hand) is kept at or below
    this [m], so no object starts inside the palm or the open fingers."""
    fixed_size: tuple[float, float, float] | None = None
    """If set, every object has exactly this size [m] (see module docstring) instead of a random scale."""
    mesh: object | None = field(default=None, repr=False)
    """Optional ``trimesh.Trimesh`` (object frame, metres) used when ``types`` contains ``"mesh"``."""

    def __post_init__(self):
        bad = [t for t in self.types if t not in OBJECT_TYPES]
        if bad or not self.types:
            raise ValueError(f"ObjectConfig.types: unknown {bad or 'empty'}; choose from {OBJECT_TYPES}")
        if "mesh" in self.types and self.mesh is None:
            raise ValueError("ObjectConfig.types contains 'mesh' but ObjectConfig.mesh is None")
        lo, hi = self.scale_range
        if not (0.0 < lo <= hi):
            raise ValueError(f"ObjectConfig.scale_range must satisfy 0 < lo <= hi, got {self.scale_range}")
        if self.mass <= 0.0 or self.base_half_size <= 0.0:
            raise ValueError("ObjectConfig.mass and base_half_size must be positive")
        if any(a > b for a, b in zip(self.offset_min, self.offset_max)):
            raise ValueError("ObjectConfig.offset_min must be <= offset_max component-wise")


def _variant_builder(kind: str, cfg: ObjectConfig) -> newton.ModelBuilder:
    """One-body builder holding the unit-scale shape of one object type."""
    b = newton.ModelBuilder()
    body = b.add_body(label=kind)
    r = cfg.base_half_size
    shape_cfg = newton.ModelBuilder.ShapeConfig(density=1000.0, mu=cfg.friction)
    if kind == "sphere":
        b.add_shape_ellipsoid(body, rx=r, ry=r, rz=r, cfg=shape_cfg)
    elif kind == "box":
        b.add_shape_box(body, hx=r, hy=r, hz=r, cfg=shape_cfg)
    elif kind == "cylinder":
        b.add_shape_cylinder(body, radius=r, half_height=r, cfg=shape_cfg)
    else:
        mesh = cfg.mesh
        b.add_shape_mesh(
            body,
            mesh=newton.Mesh(np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces).ravel()),
            cfg=shape_cfg,
        )
    return b


def add_object(builder: newton.ModelBuilder, cfg: ObjectConfig) -> tuple[int, int, int, tuple[str, ...]]:
    """Add the object body (free joint, one variant per primitive type, plus the mesh if ``cfg`` has
    one) to ``builder``'s current world. Returns (body, joint, collider shape row, variant names in
    variant-index order)."""
    body = builder.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, -10.0), wp.quat_identity()), label="object")
    joint = builder.joint_count - 1  # add_body adds the free joint
    kinds = [k for k in OBJECT_TYPES if k != "mesh" or cfg.mesh is not None]
    first_shape = builder.shape_count
    builder.add_body_variants(body, [_variant_builder(k, cfg) for k in kinds], labels=kinds)
    return body, joint, first_shape, tuple(kinds)


def random_quaternions(n: int, generator: torch.Generator, device) -> torch.Tensor:
    """Uniformly random unit quaternions (n, 4), xyzw."""
    q = torch.randn(n, 4, generator=generator, device=device)
    return q / q.norm(dim=1, keepdim=True).clamp_min(1e-9)


def support_extent(obj_type: torch.Tensor, size: torch.Tensor, quat: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Support function h(d) = max over the object of x . d for the object centred at the origin.

    Args:
        obj_type: (n,) type ids; size: (n, 3) [m]; quat: (n, 4) object rotation (xyzw) in the frame of
            ``d``; d: (3,) or (n, 3) unit direction.
    Returns: (n,) [m]. Meshes use their half AABB as a box (a conservative bound).
    """
    dl = quat_apply_inv(quat, d.expand_as(size))
    ell = torch.sqrt(((dl * size) ** 2).sum(-1))
    box = (dl.abs() * size).sum(-1)
    radial = torch.sqrt((dl[:, :2] ** 2).sum(-1).clamp_min(0.0))
    cyl = size[:, 0] * radial + size[:, 2] * dl[:, 2].abs()
    return torch.where(obj_type == 0, ell, torch.where(obj_type == 2, cyl, box))


def object_inertia(obj_type: torch.Tensor, size: torch.Tensor, mass: float, mesh_inertia=None) -> torch.Tensor:
    """Diagonal inertia (n, 3) [kg m^2] about the centre of a solid object of ``mass`` [kg].

    ``mesh_inertia`` (3,) is the principal-axis-free diagonal used for type 3 (already for ``mass``).
    """
    a2 = size**2
    ell = mass / 5.0 * torch.stack([a2[:, 1] + a2[:, 2], a2[:, 0] + a2[:, 2], a2[:, 0] + a2[:, 1]], -1)
    box = mass / 3.0 * torch.stack([a2[:, 1] + a2[:, 2], a2[:, 0] + a2[:, 2], a2[:, 0] + a2[:, 1]], -1)
    r2, h2 = a2[:, 0], a2[:, 2]
    side = mass * (3.0 * r2 + 4.0 * h2) / 12.0
    cyl = torch.stack([side, side, 0.5 * mass * r2], -1)
    t = obj_type[:, None]
    out = torch.where(t == 0, ell, torch.where(t == 2, cyl, box))
    if mesh_inertia is not None:
        out = torch.where(t == 3, mesh_inertia.to(out).expand_as(out), out)
    return out


class ObjectSampler:
    """Draws the objects of new episodes from ``cfg`` on ``device``. Its constants are copied to
    the device once: a host-to-device copy per reset would synchronize the GPU stream."""

    def __init__(self, cfg: ObjectConfig, device):
        f = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)  # noqa: E731
        self.cfg = cfg
        self.type_ids = torch.tensor([OBJECT_TYPES.index(t) for t in cfg.types], device=device)
        self.fixed_size = None if cfg.fixed_size is None else f(cfg.fixed_size)
        self.mesh_half = None if cfg.mesh is None else f(np.ptp(np.asarray(cfg.mesh.vertices), axis=0) / 2.0)
        self.identity = f([0.0, 0.0, 0.0, 1.0])
        self.offset_min, self.offset_max = f(cfg.offset_min), f(cfg.offset_max)
        self.base_position = f(cfg.base_position)
        self.up = f([0.0, 1.0, 0.0])

    def __call__(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Draw ``n`` objects: (type (n,) int64, size (n, 3) [m], position (n, 3) wrist frame [m],
        rotation (n, 4) xyzw in the wrist frame)."""
        cfg, device = self.cfg, self.type_ids.device
        pick = torch.randint(len(cfg.types), (n,), generator=generator, device=device)
        obj_type = self.type_ids[pick]
        lo, hi = cfg.scale_range
        scale = lo + (hi - lo) * torch.rand(n, 3, generator=generator, device=device)
        size = cfg.base_half_size * scale
        if self.fixed_size is not None:
            size = self.fixed_size.expand(n, 3).clone()
        size[:, 1] = torch.where(obj_type == 2, size[:, 0], size[:, 1])  # tied radial scale
        if self.mesh_half is not None:
            size = torch.where((obj_type == 3)[:, None], self.mesh_half.expand_as(size), size)
        if cfg.random_rotation:
            quat = random_quaternions(n, generator, device)
        else:
            quat = self.identity.expand(n, 4).clone()
        span = self.offset_max - self.offset_min
        pos = self.base_position + self.offset_min + span * torch.rand(n, 3, generator=generator, device=device)
        top = pos[:, 1] + support_extent(obj_type, size, quat, self.up)
        pos[:, 1] -= (top - cfg.palm_clearance_y).clamp_min(0.0)
        return obj_type, size, pos, quat


def collision_bounds(obj_type: torch.Tensor, size: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Newton's broad-phase data for a rescaled primitive: (bounding radius (n,), half AABB (n, 3)) [m],
    computed as Newton's ``compute_shape_radius`` does."""
    ell = size.max(dim=-1).values
    box = size.norm(dim=-1)
    cyl = size[:, 0] + size[:, 2]
    radius = torch.where(obj_type == 0, ell, torch.where(obj_type == 2, cyl, box))
    return radius, size.clone()
