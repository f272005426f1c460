"""Graspable objects: the primitive (and mesh) variants of the one object body per world, and their
per-episode randomisation (type, per-axis scale, rotation, offset in front of the palm).

Object frame conventions: every shape is centred at the body origin (= centre of mass).
Sizes (``size``, metres) per type:
- ``sphere`` (type 0): an ellipsoid with semi-axes ``size`` (a sphere scaled per axis is an ellipsoid);
- ``box`` (type 1): half-extents ``size``;
- ``cylinder`` (type 2): axis along local z, circular cross-section of radius ``size[0]``
  (= ``size[1]``) and half-height ``size[2]``. The two radial scales are tied (one radial draw):
  an elliptic cylinder would need a mesh, which MuJoCo cannot rescale per world at runtime;
- ``mesh`` (type 3): a fixed triangle mesh (evaluation on unseen shapes), ``size`` = the half extents
  of the smallest box centred on its centre of mass that contains it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import newton
import numpy as np
import warp as wp

__all__ = [
    "OBJECT_TYPES",
    "ObjectConfig",
    "ObjectSampling",
    "add_object",
    "bounding_radius",
    "load_mesh_file",
    "object_inertia",
    "object_sampling",
    "points_hull",
    "principal_frame_mesh",
    "sample_object",
    "support_extent",
    "unit_quat",
    "warp_mesh",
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
    palm_clearance_y: float | None = None
    """If set, the object's highest point along wrist +y (towards the back of the hand) is first
    lowered to this [m]; None leaves the drawn position. Either way the simulator then moves the
    object away from the palm until it clears every capsule of the initial hand pose
    (``SimConfig.spawn_clearance``)."""
    fixed_size: tuple[float, float, float] | None = None
    """If set, every object has exactly this size [m] (see module docstring) instead of a random scale
    (a cylinder: radius ``fixed_size[0]``, half height ``fixed_size[2]``; ``[1]`` is not used)."""
    mesh: object | None = field(default=None, repr=False, metadata={"rebuilt_from": "mesh_file"})
    """Optional ``trimesh.Trimesh`` (metres) used when ``types`` contains ``"mesh"``. It must be
    watertight (or ``mesh_convex_hull``); a point set (``trimesh.PointCloud`` or an (M, 3) array)
    stands for its convex hull. It is moved into its principal frame (centre of mass at
    the origin, principal axes along x/y/z), which is the object frame from then on, so the body's
    centre of mass and full inertia (at ``mass``) are the mesh's own. Not saved with a config: it is
    rebuilt from ``mesh_file``, and a saved config refuses a mesh given without one."""
    mesh_file: str | None = None
    """Mesh file (any format trimesh reads: .obj, .stl, .ply, ...; metres) loaded into ``mesh`` at
    construction (see :func:`load_mesh_file`). The way to give a recipe, a run or an evaluation a
    mesh: the path is what checkpoints and resumes keep (relative paths from the working directory)."""
    mesh_convex_hull: bool = False
    """Use the convex hull of ``mesh`` (any point set, e.g. a scan or an open mesh)."""

    def __post_init__(self):
        bad = [t for t in self.types if t not in OBJECT_TYPES]
        if bad or not self.types:
            raise ValueError(f"ObjectConfig.types: unknown {bad or 'empty'}; choose from {OBJECT_TYPES}")
        if self.mesh_file is not None:
            self.mesh_file = str(self.mesh_file)
            self.mesh = load_mesh_file(self.mesh_file)
        if "mesh" in self.types and self.mesh is None:
            raise ValueError("ObjectConfig.types contains 'mesh' but neither ObjectConfig.mesh nor mesh_file is set")
        if self.mesh is not None:
            self.mesh = principal_frame_mesh(self.mesh, self.mesh_convex_hull)
        lo, hi = self.scale_range
        if not (0.0 < lo <= hi):
            raise ValueError(f"ObjectConfig.scale_range must satisfy 0 < lo <= hi, got {self.scale_range}")
        if self.mass <= 0.0 or self.base_half_size <= 0.0:
            raise ValueError("ObjectConfig.mass and base_half_size must be positive")
        if not self.friction >= 0.0:
            raise ValueError(f"ObjectConfig.friction must be >= 0, got {self.friction}")
        if self.fixed_size is not None and (len(self.fixed_size) != 3 or not min(self.fixed_size) > 0.0):
            raise ValueError(f"ObjectConfig.fixed_size must be 3 sizes > 0 [m] or None, got {self.fixed_size}")
        if any(a > b for a, b in zip(self.offset_min, self.offset_max)):
            raise ValueError("ObjectConfig.offset_min must be <= offset_max component-wise")


MAX_MESH_EXTENT = 0.5
"""Largest extent of a mesh file's object [m]; a larger one is most likely in millimetres."""


def load_mesh_file(path) -> object:
    """The ``trimesh.Trimesh`` of the mesh file ``path`` (metres), as it is in the file; for a file of
    points only (a point cloud: .ply, .xyz, ...) the convex hull of its points, marked
    ``metadata["forcegrip_points"]`` = their count. A ValueError naming the file for a missing or
    unreadable file, one without triangles or points spanning a volume, or one larger than
    :data:`MAX_MESH_EXTENT` (a file in millimetres, most likely)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such mesh file")
    try:
        mesh = trimesh.load(path, force="mesh")
        empty = isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 0
        loaded = trimesh.load(path) if empty else None  # force="mesh" drops a point cloud's points
    except Exception as err:  # trimesh raises many kinds for a bad file
        raise ValueError(f"{path}: not a readable mesh ({err})") from None
    if isinstance(loaded, trimesh.PointCloud):
        mesh = points_hull(np.asarray(loaded.vertices), str(path))
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: the file holds no triangles and no points")
    if float(mesh.extents.max()) > MAX_MESH_EXTENT:
        raise ValueError(f"{path}: {mesh.extents.max():.3g} m across; meshes are read in metres (a file in mm?)")
    return mesh


def points_hull(points: np.ndarray, name: str = "the points") -> object:
    """The convex hull (a watertight ``trimesh.Trimesh``) of ``points`` (M, 3) [m], marked
    ``metadata["forcegrip_points"] = M``; a ValueError when they span no volume (fewer than 4, or
    all in one plane)."""
    import trimesh

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name}: points must be an (M, 3) array, got shape {points.shape}")
    hull = None
    with np.errstate(invalid="ignore", divide="ignore"):  # a flat hull's mass properties divide by 0
        if len(points) >= 4 and np.isfinite(points).all():
            try:
                hull = trimesh.convex.convex_hull(points)
            except Exception:  # Qhull's errors for degenerate input
                hull = None
        flat = hull is None or len(hull.faces) == 0 or not hull.volume > 1e-12
    if flat:
        raise ValueError(
            f"{name}: its {len(points)} points span no volume (a hull needs 4 finite points not in one plane)"
        )
    hull.metadata["forcegrip_points"] = len(points)
    return hull


def warp_mesh(mesh, device) -> wp.Mesh:
    """The ``trimesh.Trimesh`` ``mesh`` as a ``wp.Mesh`` on the Warp ``device`` (float32 vertices, metres),
    for distance queries; the caller keeps it alive while its ``id`` is in use."""
    return wp.Mesh(
        points=wp.array(np.asarray(mesh.vertices, dtype=np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(np.asarray(mesh.faces, dtype=np.int32).ravel(), dtype=wp.int32, device=device),
    )


def principal_frame_mesh(mesh, convex_hull: bool = False):
    """A copy of the ``trimesh.Trimesh`` ``mesh`` (or of its convex hull; a point set gives the hull
    of its points) moved so that its centre
    of mass is at the origin and its principal axes of inertia lie along x, y, z. Raises a
    ValueError for a mesh that is not a watertight solid (unless ``convex_hull``)."""
    import trimesh

    if isinstance(mesh, (trimesh.PointCloud, np.ndarray)):
        mesh = points_hull(np.asarray(getattr(mesh, "vertices", mesh)), "ObjectConfig.mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"ObjectConfig.mesh must be a trimesh.Trimesh or a point set, got {type(mesh).__name__}")
    if getattr(mesh, "_forcegrip_principal", False):
        return mesh
    m = mesh.convex_hull if convex_hull else mesh.copy()
    if not m.is_watertight or m.volume <= 0.0:
        raise ValueError(
            "ObjectConfig.mesh is not a watertight solid (open or inside-out surface); "
            "set mesh_convex_hull=True to use its convex hull"
        )
    m.apply_transform(m.principal_inertia_transform)
    m._forcegrip_principal = True
    return m


def _variant_builder(kind: str, cfg: ObjectConfig, gap: float) -> newton.ModelBuilder:
    """One-body builder holding the unit-scale shape of one object type, with contact gap ``gap`` [m]."""
    b = newton.ModelBuilder()
    b.rigid_gap = gap
    body = b.add_body(label=kind)
    r = cfg.base_half_size
    shape_cfg = newton.ModelBuilder.ShapeConfig(density=1000.0, mu=cfg.friction, gap=gap)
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
    one) to ``builder``'s current world; every variant's collider gets ``builder.rigid_gap``. Returns
    (body, joint, collider shape row, variant names in variant-index order)."""
    body = builder.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, -10.0), wp.quat_identity()), label="object")
    joint = builder.joint_count - 1  # add_body adds the free joint
    kinds = [k for k in OBJECT_TYPES if k != "mesh" or cfg.mesh is not None]
    first_shape = builder.shape_count
    builder.add_body_variants(body, [_variant_builder(k, cfg, builder.rigid_gap) for k in kinds], labels=kinds)
    return body, joint, first_shape, tuple(kinds)


@wp.func
def support_extent(obj_type: int, size: wp.vec3, quat: wp.quat, d: wp.vec3) -> float:
    """Support function h(d) = max over the object of x . d [m] for the object of ``obj_type`` and
    ``size`` [m] centred at the origin and rotated by ``quat``; ``d`` a unit direction in the frame
    of ``quat``. Meshes use their ``size`` box about the centre of mass (a conservative bound)."""
    dl = wp.quat_rotate_inv(quat, d)
    if obj_type == 0:
        return wp.length(wp.cw_mul(dl, size))
    if obj_type == 2:
        return size[0] * wp.sqrt(dl[0] * dl[0] + dl[1] * dl[1]) + size[2] * wp.abs(dl[2])
    return wp.abs(dl[0]) * size[0] + wp.abs(dl[1]) * size[1] + wp.abs(dl[2]) * size[2]


@wp.func
def object_inertia(obj_type: int, size: wp.vec3, mass: float, mesh_inertia: wp.vec3) -> wp.vec3:
    """Diagonal inertia [kg m^2] about the centre of a solid object of ``mass`` [kg];
    ``mesh_inertia`` is the diagonal used for type 3 (already for ``mass``)."""
    a = wp.cw_mul(size, size)
    if obj_type == 3:
        return mesh_inertia
    if obj_type == 2:
        side = mass * (3.0 * a[0] + 4.0 * a[2]) / 12.0
        return wp.vec3(side, side, 0.5 * mass * a[0])
    k = mass / 3.0
    if obj_type == 0:
        k = mass / 5.0
    return k * wp.vec3(a[1] + a[2], a[0] + a[2], a[0] + a[1])


@wp.func
def bounding_radius(obj_type: int, size: wp.vec3) -> float:
    """Newton's broad-phase bounding radius of a rescaled primitive [m] (as ``compute_shape_radius``)."""
    if obj_type == 0:
        return wp.max(wp.max(size[0], size[1]), size[2])
    if obj_type == 2:
        return size[0] + size[2]
    return wp.length(size)


@wp.func
def unit_quat(q: wp.vec4) -> wp.quat:
    """Normalised quaternion (xyzw) from four normal draws: uniformly random on SO(3)."""
    q = q / wp.max(wp.length(q), 1.0e-9)
    return wp.quat(q[0], q[1], q[2], q[3])


@wp.struct
class ObjectSampling:
    """Constants of the per-episode object draw (from :class:`ObjectConfig`), lengths in metres,
    positions in the wrist frame."""

    type_ids: wp.array(dtype=wp.int32)
    base_half_size: float
    scale_lo: float
    scale_hi: float
    use_fixed_size: int
    fixed_size: wp.vec3
    mesh_half: wp.vec3
    base_position: wp.vec3
    offset_min: wp.vec3
    offset_max: wp.vec3
    random_rotation: int
    palm_clearance_y: float


def object_sampling(cfg: ObjectConfig, device) -> ObjectSampling:
    """The :class:`ObjectSampling` constants of ``cfg`` on ``device`` (made once per simulator)."""
    c = ObjectSampling()
    c.type_ids = wp.array([OBJECT_TYPES.index(t) for t in cfg.types], dtype=wp.int32, device=device)
    c.base_half_size = cfg.base_half_size
    c.scale_lo, c.scale_hi = cfg.scale_range
    c.use_fixed_size = int(cfg.fixed_size is not None)
    c.fixed_size = wp.vec3(*(cfg.fixed_size or (0.0, 0.0, 0.0)))
    # the mesh's box about its centre of mass (its frame's origin, generally not the box's centre):
    # the broad phase's bounds, the clearance's support and the bounding radius must contain it all
    half = (0.0, 0.0, 0.0) if cfg.mesh is None else np.abs(np.asarray(cfg.mesh.vertices)).max(axis=0)
    c.mesh_half = wp.vec3(*[float(x) for x in half])
    c.base_position = wp.vec3(*cfg.base_position)
    c.offset_min, c.offset_max = wp.vec3(*cfg.offset_min), wp.vec3(*cfg.offset_max)
    c.random_rotation = int(cfg.random_rotation)
    c.palm_clearance_y = 1.0e9 if cfg.palm_clearance_y is None else cfg.palm_clearance_y
    return c


@wp.func
def sample_object(c: ObjectSampling, pick: int, u_scale: wp.vec3, u_offset: wp.vec3, n_quat: wp.vec4):
    """One object from uniform draws ``u_scale``, ``u_offset`` in [0, 1), normal draws ``n_quat`` and
    a type draw ``pick``: (type id, size [m], position (wrist frame) [m], rotation xyzw (wrist frame)).
    The position is lowered along wrist -y until the object's top clears ``palm_clearance_y``."""
    obj_type = c.type_ids[pick]
    size = c.base_half_size * (wp.vec3(c.scale_lo) + (c.scale_hi - c.scale_lo) * u_scale)
    if c.use_fixed_size != 0:
        size = c.fixed_size
    if obj_type == 2:
        size = wp.vec3(size[0], size[0], size[2])  # tied radial scale
    if obj_type == 3:
        size = c.mesh_half
    quat = wp.quat_identity()
    if c.random_rotation != 0:
        quat = unit_quat(n_quat)
    pos = c.base_position + c.offset_min + wp.cw_mul(c.offset_max - c.offset_min, u_offset)
    top = pos[1] + support_extent(obj_type, size, quat, wp.vec3(0.0, 1.0, 0.0))
    pos = pos - wp.vec3(0.0, wp.max(top - c.palm_clearance_y, 0.0), 0.0)
    return obj_type, size, pos, quat
