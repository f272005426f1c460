"""Signed distance, nearest surface point and outward normal of one object, as Warp functions.

Every function takes a query point ``p`` in the object's local frame [m] and returns a
:class:`SurfacePoint` in the same frame. Shapes (the ``OBJ_*`` codes used by the sensor kernels):

- ``OBJ_ELLIPSOID``: centred at the origin, semi-axes ``size`` [m] (a sphere when they are equal).
- ``OBJ_BOX``: centred at the origin, half-extents ``size`` [m].
- ``OBJ_CYLINDER``: circular, axis local z, radius ``size.x``, half-height ``size.z`` [m]
  (``size.y`` is ignored).
- ``OBJ_MESH``: a watertight, outward-wound :class:`warp.Mesh` in metres; ``size`` is ignored.

Normal convention: outside an object the normal is the unit vector from the nearest surface point
to the query point (the distance gradient: the face normal over a face, the bisecting direction
at an edge, rim or corner); inside, it is the outward face normal at the nearest surface point.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # forward-only sensors

__all__ = [
    "OBJ_BOX",
    "OBJ_CYLINDER",
    "OBJ_ELLIPSOID",
    "OBJ_MESH",
    "SurfacePoint",
    "box_surface",
    "cylinder_surface",
    "ellipsoid_surface",
    "mesh_surface",
    "object_bound_radius",
    "object_surface",
]

OBJ_ELLIPSOID = wp.constant(0)
OBJ_BOX = wp.constant(1)
OBJ_CYLINDER = wp.constant(2)
OBJ_MESH = wp.constant(3)

ELLIPSOID_MAX_ITERS = wp.constant(100)
"""Cap on the safeguarded-Newton iterations (float64); 6-10 are typical, about 35 the most seen."""

ELLIPSOID_REL_TOL = wp.constant(wp.float64(1.0e-12))
"""The iteration stops when its step on s is below this fraction of s + 1 (<= every s + r_i), so the
nearest point's coordinates carry a relative error of about this size (or when the step is down
at float64 rounding of s, for roots just above s = -1)."""

MESH_NORMAL_EPS = wp.constant(1.0e-5)
"""Below this distance [m] outside a mesh, the face normal replaces the (noisy) direction p - q."""


@wp.struct
class SurfacePoint:
    """Nearest surface point of an object to a query point, object frame.

    Attributes:
        point: nearest point on the surface [m] (also for query points inside the object).
        normal: outward unit normal there (see the module docstring at edges and corners).
        sdf: signed distance [m]: > 0 outside, < 0 inside, 0 on the surface.

    A mesh with no face within the query's ``max_dist`` gives ``point`` = the query point,
    ``normal`` = 0 and ``sdf`` = ``max_dist``.
    """

    point: wp.vec3
    normal: wp.vec3
    sdf: float


@wp.func
def _surface_point(point: wp.vec3, normal: wp.vec3, sdf: float):
    s = SurfacePoint()
    s.point = point
    s.normal = normal
    s.sdf = sdf
    return s


@wp.func
def _sign(x: float):
    """+1 for x >= 0, else -1 (picks a side on the symmetry planes)."""
    return wp.where(x >= 0.0, 1.0, -1.0)


@wp.func
def box_surface(p: wp.vec3, half: wp.vec3):
    """Box with half-extents ``half`` [m] centred at the origin, closed form."""
    q = wp.vec3(
        wp.clamp(p[0], -half[0], half[0]),
        wp.clamp(p[1], -half[1], half[1]),
        wp.clamp(p[2], -half[2], half[2]),
    )
    d = wp.length(p - q)
    if d > 0.0:
        return _surface_point(q, (p - q) / d, d)
    # inside (or on the surface): push the coordinate with the smallest clearance onto its face
    gap = half - wp.vec3(wp.abs(p[0]), wp.abs(p[1]), wp.abs(p[2]))
    axis = wp.int32(wp.argmin(gap))
    s = _sign(p[axis])
    q[axis] = s * half[axis]
    n = wp.vec3(0.0)
    n[axis] = s
    return _surface_point(q, n, -gap[axis])


@wp.func
def cylinder_surface(p: wp.vec3, radius: float, half_height: float):
    """Circular cylinder along local z, closed form."""
    rho = wp.sqrt(p[0] * p[0] + p[1] * p[1])
    u = wp.vec3(1.0, 0.0, 0.0)  # radial direction; any is right on the axis
    if rho > 0.0:
        u = wp.vec3(p[0] / rho, p[1] / rho, 0.0)
    if rho > radius or wp.abs(p[2]) > half_height:
        # offset from the nearest point, built from the excesses so that it is exactly nonzero
        dz = p[2] - wp.clamp(p[2], -half_height, half_height)
        off = u * wp.max(rho - radius, 0.0) + wp.vec3(0.0, 0.0, dz)
        d = wp.length(off)
        return _surface_point(p - off, off / d, d)
    side_gap = radius - rho
    cap_gap = half_height - wp.abs(p[2])
    if side_gap <= cap_gap:
        return _surface_point(u * radius + wp.vec3(0.0, 0.0, p[2]), u, -side_gap)
    s = _sign(p[2])
    return _surface_point(wp.vec3(p[0], p[1], s * half_height), wp.vec3(0.0, 0.0, s), -cap_gap)


@wp.func
def _ellipsoid_g(s: wp.float64, r: wp.vec3d, z: wp.vec3d):
    """Eberly's G(s) = sum_i (r_i z_i / (s + r_i))^2 - 1 (convex, decreasing in s > -1) and G'(s)."""
    g = wp.float64(-1.0)
    dg = wp.float64(0.0)
    for i in range(3):
        if z[i] > wp.float64(0.0):  # zero terms stay zero, also at s = -r_i
            t = r[i] * z[i] / (s + r[i])
            g += t * t
            dg -= wp.float64(2.0) * t * t / (s + r[i])
    return g, dg


@wp.func
def _ellipsoid_root(s_lo: wp.float64, s_hi: wp.float64, r: wp.vec3d, z: wp.vec3d):
    """Root of G in the bracket [s_lo, s_hi] (G(s_lo) >= 0 >= G(s_hi)): Newton steps, with a
    bisection whenever a step would leave the bracket or shrink it too slowly (rtsafe)."""
    half = wp.float64(0.5)
    s = half * (s_lo + s_hi)
    step = s_hi - s_lo
    step_old = step
    g, dg = _ellipsoid_g(s, r, z)
    for _ in range(ELLIPSOID_MAX_ITERS):
        leaves_bracket = ((s - s_hi) * dg - g) * ((s - s_lo) * dg - g) > wp.float64(0.0)
        too_slow = wp.abs(wp.float64(2.0) * g) > wp.abs(step_old * dg)
        if leaves_bracket or too_slow:
            step_old = step
            step = half * (s_hi - s_lo)
            s = s_lo + step
        else:
            step_old = step
            step = g / dg
            s = s - step
        # converged: the step is tiny next to s + 1, or down at float64 rounding of s itself
        if wp.abs(step) <= ELLIPSOID_REL_TOL * (s_lo + wp.float64(1.0)) + wp.float64(1.0e-15) * wp.abs(s):
            break
        g, dg = _ellipsoid_g(s, r, z)
        if g > wp.float64(0.0):
            s_lo = s
        else:
            s_hi = s
    return s


@wp.func
def ellipsoid_surface(p: wp.vec3, axes: wp.vec3):
    """Ellipsoid with semi-axes ``axes`` [m] centred at the origin.

    Eberly, "Distance from a point to an ellipse, an ellipsoid, or a hyperellipsoid" (2013): the
    nearest point is x_i = r_i y_i / (s + r_i) (y = |p| per axis, r_i = (a_i / a_min)^2,
    z_i = y_i / a_i), s the root of G(s), bracketed as in Eberly and found by safeguarded Newton
    in float64. When y is zero on the smallest axis and the point lies deep enough inside, the
    root sits at s = -1 and x leaves the y = 0 plane along that axis. No sorting of the axes.
    """
    a = wp.vec3d(wp.float64(axes[0]), wp.float64(axes[1]), wp.float64(axes[2]))
    y = wp.vec3d(wp.float64(wp.abs(p[0])), wp.float64(wp.abs(p[1])), wp.float64(wp.abs(p[2])))
    m = wp.int32(wp.argmin(a))
    one = wp.float64(1.0)
    zero = wp.float64(0.0)
    r = wp.vec3d(zero)
    z = wp.vec3d(zero)
    for i in range(3):
        r[i] = (a[i] / a[m]) * (a[i] / a[m])
        z[i] = y[i] / a[i]
    g0 = wp.dot(z, z) - one  # < 0 inside

    # G(s) >= 0 where any single term reaches 1: at s = r_i (z_i - 1)
    s_lo = -one
    for i in range(3):
        if z[i] > zero:
            s_lo = wp.max(s_lo, r[i] * (z[i] - one))

    x = wp.vec3d(zero)
    interior = False
    if s_lo == -one:
        # every smallest-axis y is 0 and no term reaches 1 at s = -1: try the root s = -1
        g_red = -one
        for i in range(3):
            if z[i] > zero:
                t = r[i] * z[i] / (r[i] - one)
                g_red += t * t
                x[i] = r[i] * y[i] / (r[i] - one)
        if g_red <= zero:
            interior = True
            x[m] = a[m] * wp.sqrt(-g_red)
    if not interior:
        s_hi = zero
        if g0 > zero:
            s_hi = wp.length(wp.cw_mul(r, z)) - one
        s = _ellipsoid_root(s_lo, s_hi, r, z)
        for i in range(3):
            if z[i] > zero:
                x[i] = r[i] * y[i] / (s + r[i])

    q = wp.vec3(_sign(p[0]) * wp.float32(x[0]), _sign(p[1]) * wp.float32(x[1]), _sign(p[2]) * wp.float32(x[2]))
    grad = wp.vec3(q[0] / (axes[0] * axes[0]), q[1] / (axes[1] * axes[1]), q[2] / (axes[2] * axes[2]))
    d = wp.float32(wp.length(x - y))
    return _surface_point(q, wp.normalize(grad), wp.where(g0 < wp.float64(0.0), -d, d))


@wp.func
def mesh_surface(p: wp.vec3, mesh_id: wp.uint64, max_dist: float):
    """Triangle mesh, via ``wp.mesh_query_point_sign_normal`` (angle-weighted pseudo-normal sign).

    Only faces within ``max_dist`` [m] are searched. The normal inside (or within
    ``MESH_NORMAL_EPS`` of the surface) is the nearest face's geometric normal.
    """
    res = wp.mesh_query_point_sign_normal(mesh_id, p, max_dist)
    if not res.result:
        s = SurfacePoint()
        s.point = p
        s.sdf = max_dist
        return s
    q = wp.mesh_eval_position(mesh_id, res.face, res.u, res.v)
    d = wp.length(p - q)
    n = wp.mesh_eval_face_normal(mesh_id, res.face)
    if res.sign >= 0.0 and d > MESH_NORMAL_EPS:
        n = (p - q) / d
    return _surface_point(q, n, wp.where(res.sign < 0.0, -d, d))


@wp.func
def object_bound_radius(obj_type: wp.int32, size: wp.vec3):
    """Radius [m] of a sphere about the object-frame origin that holds the primitive (-1 for a
    mesh: no bound). A point farther than ``radius + r`` from the origin is farther than r from
    the object."""
    if obj_type == OBJ_BOX:
        return wp.length(size)
    if obj_type == OBJ_CYLINDER:
        return wp.sqrt(size[0] * size[0] + size[2] * size[2])
    if obj_type == OBJ_MESH:
        return -1.0
    return wp.max(size[0], wp.max(size[1], size[2]))


@wp.func
def object_surface(p: wp.vec3, obj_type: wp.int32, size: wp.vec3, mesh_id: wp.uint64, max_dist: float):
    """Dispatch on ``obj_type`` (``OBJ_*``); ``p`` in the object frame [m]."""
    if obj_type == OBJ_BOX:
        return box_surface(p, size)
    if obj_type == OBJ_CYLINDER:
        return cylinder_surface(p, size[0], size[2])
    if obj_type == OBJ_MESH:
        return mesh_surface(p, mesh_id, max_dist)
    return ellipsoid_surface(p, size)
