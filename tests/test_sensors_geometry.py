"""Sensors against analytic answers: closest points, normals, distances and voxel occupancy.

Every closest-point case goes through the whole chain: query points fixed at random offsets in
randomly posed bodies, a rotated and translated object, a rotated wrist; the expected values are
object-frame answers rotated into the wrist frame.
"""

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.sensors import (
    OBJ_BOX,
    OBJ_CYLINDER,
    OBJ_ELLIPSOID,
    OBJ_MESH,
    ClosestPointSensor,
    ObjectGeometry,
    VoxelSensor,
)
from forcegrip_rl.sensors.geometry import object_surface

wp.init()
DEVICE = "cpu"
TOL = 1e-4  # [m] and for unit normals


# ----------------------------------------------------------------------------- numpy helpers
def quat_rotate(q, v):
    """Rotate v (..., 3) by unit quaternions q (..., 4) xyzw."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_conj(q):
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def random_quat(rng, shape=()):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def axis_angle_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def objects(obj_type, size, pose, mesh_id=0):
    n = len(pose)
    return ObjectGeometry.from_torch(
        torch.tensor(np.broadcast_to(obj_type, (n,)), dtype=torch.int32),
        torch.tensor(np.broadcast_to(size, (n, 3)), dtype=torch.float32),
        torch.tensor(pose, dtype=torch.float32),
        mesh_id,
    )


def random_object_pose(rng, n):
    return np.concatenate([rng.uniform(-0.3, 0.3, (n, 3)), random_quat(rng, (n,))], axis=1)


def sense(obj_type, size, obj_pose, local_points, wrist_q, rng, mesh_id=0):
    """Closest-point sensor for query points given in each world's object frame.

    local_points: (N, P, 3). Point i rides body i + 1 (random pose) at a random offset; body 0 is
    the wrist with rotation wrist_q (N, 4). Returns (vec, normal, dist) as numpy and the rotation
    taking object-frame vectors to the wrist frame, as a function.
    """
    n, p, _ = local_points.shape
    offsets = rng.uniform(-0.05, 0.05, (p, 3))
    body_rot = random_quat(rng, (n, p))
    p_world = obj_pose[:, None, :3] + quat_rotate(obj_pose[:, None, 3:], local_points)
    body_pos = p_world - quat_rotate(body_rot, np.broadcast_to(offsets, (n, p, 3)))
    wrist = np.concatenate([rng.uniform(-0.5, 0.5, (n, 1, 3)), wrist_q[:, None]], axis=2)
    body_q = np.concatenate([wrist, np.concatenate([body_pos, body_rot], axis=2)], axis=1)
    sensor = ClosestPointSensor(np.arange(1, p + 1), offsets, n, DEVICE)
    obj = objects(obj_type, size, obj_pose, mesh_id)
    vec, normal, dist = sensor(torch.tensor(body_q, dtype=torch.float32), obj)

    def to_wrist(v):
        return quat_rotate(quat_conj(wrist_q)[:, None], quat_rotate(obj_pose[:, None, 3:], v))

    return vec.numpy(), normal.numpy(), dist.numpy(), to_wrist


def check_closest(obj_type, size, local_points, exp_vec, exp_normal, exp_dist, seed=0, tol=TOL):
    """Place the same object-frame cases in 3 worlds with different object poses and wrist rotations."""
    rng = np.random.default_rng(seed)
    n = 3
    pose = random_object_pose(rng, n)
    wrist_q = random_quat(rng, (n,))
    pts = np.broadcast_to(local_points, (n,) + np.shape(local_points)).copy()
    vec, normal, dist, to_wrist = sense(obj_type, size, pose, pts, wrist_q, rng)
    ones = np.ones((n, 1, 1))
    np.testing.assert_allclose(vec, to_wrist(exp_vec * ones), atol=tol)
    np.testing.assert_allclose(normal, to_wrist(exp_normal * ones), atol=tol)
    np.testing.assert_allclose(dist, np.broadcast_to(exp_dist, dist.shape), atol=tol)


@wp.kernel
def _surface_kernel(
    p: wp.array(dtype=wp.vec3),
    obj_type: int,
    size: wp.vec3,
    point: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    sdf: wp.array(dtype=float),
):
    i = wp.tid()
    s = object_surface(p[i], obj_type, size, wp.uint64(0), 1.0)
    point[i] = s.point
    normal[i] = s.normal
    sdf[i] = s.sdf


def surface(obj_type, size, p):
    """geometry.object_surface in the object frame: (nearest surface point, normal, sdf)."""
    n = len(p)
    outs = [wp.zeros(n, dtype=wp.vec3, device=DEVICE), wp.zeros(n, dtype=wp.vec3, device=DEVICE)]
    outs.append(wp.zeros(n, dtype=float, device=DEVICE))
    pts = wp.array(np.asarray(p, np.float32), dtype=wp.vec3, device=DEVICE)
    inputs = [pts, obj_type, wp.vec3(*size)]
    wp.launch(_surface_kernel, dim=n, inputs=inputs, outputs=outs, device=DEVICE)
    return [o.numpy() for o in outs]


# ----------------------------------------------------------------------------- the wrist frame
def test_wrist_rotation_is_applied_to_vectors_and_normals():
    """Box at the world origin, wrist turned +90 deg about world z: world -x reads as wrist +y."""
    rng = np.random.default_rng(1)
    pose = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    wrist_q = axis_angle_quat([0, 0, 1], np.pi / 2)[None]
    point = np.array([[[0.08, 0.01, 0.0]]])
    vec, normal, dist, _ = sense(OBJ_BOX, (0.05, 0.03, 0.02), pose, point, wrist_q, rng)
    np.testing.assert_allclose(vec[0, 0], [0.0, 0.03, 0.0], atol=1e-6)  # world (-0.03, 0, 0)
    np.testing.assert_allclose(normal[0, 0], [0.0, -1.0, 0.0], atol=1e-6)  # world (1, 0, 0)
    np.testing.assert_allclose(dist[0, 0], 0.03, atol=1e-6)


# ----------------------------------------------------------------------------- box
BOX_HALF = np.array([0.05, 0.03, 0.02])
BOX_CASES = [  # object-frame point, closest point, normal
    ((0.08, 0.01, -0.005), (0.05, 0.01, -0.005), (1, 0, 0)),  # face
    ((0.01, -0.07, 0.0), (0.01, -0.03, 0.0), (0, -1, 0)),  # face
    ((0.08, 0.07, 0.0), (0.05, 0.03, 0.0), (0.6, 0.8, 0)),  # edge
    ((-0.07, -0.05, 0.04), (-0.05, -0.03, 0.02), np.array([-1, -1, 1]) / np.sqrt(3)),  # corner
    ((0.04, 0.0, 0.005), (0.04, 0.0, 0.005), (1, 0, 0)),  # inside, nearest face +x
    ((0.0, -0.02, 0.0), (0.0, -0.02, 0.0), (0, -1, 0)),  # inside, nearest face -y
    ((0.01, 0.005, -0.018), (0.01, 0.005, -0.018), (0, 0, -1)),  # inside, nearest face -z
]


def _cases(cases):
    p, c, n = (np.array([case[k] for case in cases], float) for k in range(3))
    return p, c - p, n, np.linalg.norm(c - p, axis=1)


def test_box_faces_edges_corners_inside():
    check_closest(OBJ_BOX, BOX_HALF, *_cases(BOX_CASES))


def test_box_surface_inside_is_the_nearest_face():
    point, normal, sdf = surface(OBJ_BOX, BOX_HALF, [(0.04, 0.0, 0.005), (0.0, -0.02, 0.0)])
    np.testing.assert_allclose(point, [(0.05, 0.0, 0.005), (0.0, -0.03, 0.0)], atol=1e-6)
    np.testing.assert_allclose(normal, [(1, 0, 0), (0, -1, 0)], atol=1e-6)
    np.testing.assert_allclose(sdf, [-0.01, -0.01], atol=1e-6)


# ----------------------------------------------------------------------------- cylinder
CYL_SIZE = np.array([0.04, 0.04, 0.06])  # radius, (radius), half-height
CYL_CASES = [
    ((0.07, 0.0, 0.01), (0.04, 0.0, 0.01), (1, 0, 0)),  # side
    ((0.06, 0.08, -0.02), (0.024, 0.032, -0.02), (0.6, 0.8, 0)),  # side, off-axis direction
    ((0.01, -0.02, 0.09), (0.01, -0.02, 0.06), (0, 0, 1)),  # top cap
    ((0.0, 0.0, -0.08), (0.0, 0.0, -0.06), (0, 0, -1)),  # bottom cap, on the axis
    ((0.07, 0.0, -0.1), (0.04, 0.0, -0.06), (0.6, 0, -0.8)),  # rim
    ((0.0, 0.035, 0.0), (0.0, 0.035, 0.0), (0, 1, 0)),  # inside, nearest the side
    ((0.01, 0.0, -0.055), (0.01, 0.0, -0.055), (0, 0, -1)),  # inside, nearest the bottom cap
]


def test_cylinder_side_cap_rim_inside():
    check_closest(OBJ_CYLINDER, CYL_SIZE, *_cases(CYL_CASES))


def test_cylinder_random_points_closed_form():
    rng = np.random.default_rng(7)
    radius, half_h = CYL_SIZE[0], CYL_SIZE[2]
    p = np.concatenate([rng.uniform(-0.2, 0.2, (30, 3)), rng.uniform(-1, 1, (30, 3)) * CYL_SIZE])
    rho = np.hypot(p[:, 0], p[:, 1])
    side_gap, cap_gap = radius - rho, half_h - np.abs(p[:, 2])
    inside = (side_gap >= 0) & (cap_gap >= 0)
    keep = ~inside | (np.abs(side_gap - cap_gap) > 1e-3)  # no inside point near a side/cap tie
    p, rho, side_gap, cap_gap, inside = (a[keep] for a in (p, rho, side_gap, cap_gap, inside))
    assert inside.sum() >= 10 and (~inside).sum() >= 20
    u = np.stack([p[:, 0] / rho, p[:, 1] / rho, 0 * rho], axis=1)
    dz = p[:, 2] - np.clip(p[:, 2], -half_h, half_h)
    off = u * np.maximum(rho - radius, 0)[:, None] + np.stack([0 * rho, 0 * rho, dz], axis=1)
    dist = np.linalg.norm(off, axis=1)
    cap_n = np.stack([0 * rho, 0 * rho, np.sign(p[:, 2])], axis=1)
    n_inside = np.where((side_gap <= cap_gap)[:, None], u, cap_n)
    normal = np.where(inside[:, None], n_inside, off / np.maximum(dist, 1e-12)[:, None])
    check_closest(OBJ_CYLINDER, CYL_SIZE, p, -off, normal, dist, seed=8)
    _, _, sdf = surface(OBJ_CYLINDER, CYL_SIZE, p)
    np.testing.assert_allclose(sdf, np.where(inside, -np.minimum(side_gap, cap_gap), dist), atol=1e-6)


def test_cylinder_surface_inside():
    point, normal, sdf = surface(OBJ_CYLINDER, CYL_SIZE, [(0.0, 0.035, 0.0), (0.01, 0.0, -0.055)])
    np.testing.assert_allclose(point, [(0.0, 0.04, 0.0), (0.01, 0.0, -0.06)], atol=1e-6)
    np.testing.assert_allclose(normal, [(0, 1, 0), (0, 0, -1)], atol=1e-6)
    np.testing.assert_allclose(sdf, [-0.005, -0.005], atol=1e-6)


# ----------------------------------------------------------------------------- sphere and ellipsoid
def _random_points(rng, n, r_min, r_max):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(r_min, r_max, (n, 1))


def test_sphere_outside_and_inside():
    radius = 0.05
    p = _random_points(np.random.default_rng(2), 24, 0.005, 0.5)
    r = np.linalg.norm(p, axis=1, keepdims=True)
    n = p / r
    inside = r[:, 0] < radius
    vec = np.where(inside[:, None], 0.0, n * radius - p)
    check_closest(OBJ_ELLIPSOID, (radius,) * 3, p, vec, n, np.maximum(r[:, 0] - radius, 0.0))
    point, normal, sdf = surface(OBJ_ELLIPSOID, (radius,) * 3, p)
    np.testing.assert_allclose(point, n * radius, atol=1e-6)
    np.testing.assert_allclose(sdf, r[:, 0] - radius, atol=1e-6)


def ellipsoid_reference(a, p):
    """Nearest point on the ellipsoid by the largest real root of the degree-6 polynomial in t
    (x_i = a_i^2 p_i / (a_i^2 + t)), polished by Newton; p must have no zero coordinate."""
    a2, y2 = np.asarray(a, float) ** 2, np.asarray(p, float) ** 2
    P = np.polynomial.Polynomial
    lin = [P([a2[i], 1.0]) for i in range(3)]
    prod = lin[0] ** 2 * lin[1] ** 2 * lin[2] ** 2
    others = [np.prod([lin[j] ** 2 for j in range(3) if j != i]) for i in range(3)]
    poly = sum(a2[i] * y2[i] * others[i] for i in range(3)) - prod
    roots = poly.roots()
    t = roots[np.abs(roots.imag) < 1e-9 * (1 + np.abs(roots.real))].real.max()
    for _ in range(8):  # F(t) = sum a2 y2 / (a2 + t)^2 - 1
        f = np.sum(a2 * y2 / (a2 + t) ** 2) - 1
        t -= f / np.sum(-2 * a2 * y2 / (a2 + t) ** 3)
    x = a2 * np.asarray(p, float) / (a2 + t)
    return x


@pytest.mark.parametrize("axes", [(0.12, 0.05, 0.02), (0.015, 0.15, 0.08)])
def test_ellipsoid_against_polynomial_reference(axes):
    rng = np.random.default_rng(3)
    axes = np.array(axes)
    p = np.concatenate([_random_points(rng, 16, 0.02, 0.5), rng.uniform(-0.6, 0.6, (12, 3)) * axes])
    inside = np.sum((p / axes) ** 2, axis=1) < 1
    assert 4 <= inside.sum() <= 24
    x = np.array([ellipsoid_reference(axes, q) for q in p])
    # the reference is the global minimum: no point of a dense surface sampling is closer
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 400), np.linspace(0, np.pi, 200))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1).reshape(-1, 1, 3)
    sampled = np.linalg.norm(axes * sphere - p, axis=2).min(axis=0)
    assert np.all(np.linalg.norm(p - x, axis=1) <= sampled + 1e-9)
    n = x / axes**2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = np.linalg.norm(x - p, axis=1)
    vec = np.where(inside[:, None], 0.0, x - p)
    check_closest(OBJ_ELLIPSOID, axes, p, vec, n, np.where(inside, 0.0, d), tol=1e-5)
    point, normal, sdf = surface(OBJ_ELLIPSOID, axes, p)
    np.testing.assert_allclose(point, x, atol=1e-6)
    np.testing.assert_allclose(normal, n, atol=1e-5)
    np.testing.assert_allclose(sdf, np.where(inside, -d, d), atol=1e-6)


def test_ellipsoid_points_on_symmetry_planes():
    """Zero coordinates. Inside on the long axis with a0 y0 < a0^2 - a2^2 (and at the centre) the
    nearest point leaves the axis towards the smallest axis's pole (Eberly's s = -1 root); past
    that, and on an axis outside, it is the axis's own vertex."""
    axes = (0.1, 0.06, 0.03)
    y0 = np.array([0.0, 0.01, 0.07])  # by hand: x0 = a0^2 y0 / (a0^2 - a2^2), x2 from the surface
    x0 = 0.1**2 * y0 / (0.1**2 - 0.03**2)
    x2 = 0.03 * np.sqrt(1 - (x0 / 0.1) ** 2)
    pole = np.stack([x0, 0 * x0, x2], axis=1)
    others = [(0, 0, 0.01), (0.095, 0, 0), (0.2, 0, 0), (0, -0.1, 0)]  # -> vertex of their axis
    p = np.concatenate([np.stack([y0, 0 * y0, 0 * y0], 1), others])
    point, normal, sdf = surface(OBJ_ELLIPSOID, axes, p)
    vertex = [(0, 0, 0.03), (0.1, 0, 0), (0.1, 0, 0), (0, -0.06, 0)]
    np.testing.assert_allclose(point, np.concatenate([pole, vertex]), atol=1e-6)
    sdf_vertex = [-0.02, -0.005, 0.1, 0.04]
    np.testing.assert_allclose(sdf, np.concatenate([-np.hypot(x0 - y0, x2), sdf_vertex]), atol=1e-6)
    n = pole / np.array(axes) ** 2
    n_vertex = [(0, 0, 1), (1, 0, 0), (1, 0, 0), (0, -1, 0)]
    n = np.concatenate([n / np.linalg.norm(n, axis=1, keepdims=True), n_vertex])
    np.testing.assert_allclose(normal, n, atol=1e-5)


# ----------------------------------------------------------------------------- triangle mesh
def test_trimesh_box_matches_analytic_box():
    rng = np.random.default_rng(4)
    tm = trimesh.creation.box(extents=2 * BOX_HALF)
    mesh = wp.Mesh(
        points=wp.array(tm.vertices.astype(np.float32), dtype=wp.vec3, device=DEVICE),
        indices=wp.array(tm.faces.astype(np.int32).ravel(), dtype=wp.int32, device=DEVICE),
    )
    p = np.concatenate([rng.uniform(-0.3, 0.3, (40, 3)), rng.uniform(-1, 1, (40, 3)) * BOX_HALF])
    gaps = np.sort(BOX_HALF - np.abs(p), axis=1)
    p = p[(gaps[:, 0] < 0) | (gaps[:, 1] - gaps[:, 0] > 1e-3)]  # drop inside points near a tie of faces
    pose = random_object_pose(rng, 1).repeat(2, axis=0)
    wrist_q = random_quat(rng, (1,)).repeat(2, axis=0)
    pts = np.stack([p, p])
    obj = np.array([OBJ_BOX, OBJ_MESH])
    vec, normal, dist, _ = sense(obj, BOX_HALF, pose, pts, wrist_q, rng, mesh_id=mesh.id)
    assert (dist[0] == 0).sum() >= 20 and (dist[0] > 0).sum() >= 20
    np.testing.assert_allclose(vec[1], vec[0], atol=TOL)
    np.testing.assert_allclose(normal[1], normal[0], atol=TOL)
    np.testing.assert_allclose(dist[1], dist[0], atol=TOL)


def test_mesh_beyond_max_dist_reads_as_not_found():
    tm = trimesh.creation.box(extents=2 * BOX_HALF)
    mesh = wp.Mesh(
        points=wp.array(tm.vertices.astype(np.float32), dtype=wp.vec3, device=DEVICE),
        indices=wp.array(tm.faces.astype(np.int32).ravel(), dtype=wp.int32, device=DEVICE),
    )
    identity = np.array([[[0, 0, 0, 0, 0, 0, 1.0]]], np.float32)
    body_q = wp.array(identity, dtype=wp.transform, device=DEVICE)  # (1, 1) Warp input
    obj = objects(OBJ_MESH, 0, np.array([[0.0, 0, 0.35, 0, 0, 0, 1]]), mesh.id)
    vec, normal, dist = ClosestPointSensor([0], [[0, 0, 0]], 1, DEVICE, max_dist=0.2)(body_q, obj)
    occ = VoxelSensor(0, [[0, 0, 0]], 0.1, 1, DEVICE, max_dist=0.2)(body_q, obj)
    np.testing.assert_allclose(dist.numpy(), [[0.2]])
    assert np.all(vec.numpy() == 0) and np.all(normal.numpy() == 0) and occ.item() == 0.0


# ----------------------------------------------------------------------------- voxel occupancy
def test_voxel_values_on_hand_computed_cells():
    """Cells on a rotated body around a rotated box; per-cell ranges r of 4 mm and 2 cm."""
    rng = np.random.default_rng(5)
    r = np.array([0.004, 0.004, 0.004, 0.004, 0.02, 0.02, 0.02])
    hx = BOX_HALF[0]
    local = np.array(
        [
            (0.01, 0.0, 0.0),  # inside -> 1
            (hx + 0.002, 0.0, 0.0),  # d = r / 2 -> 0.5
            (hx + 0.001, 0.005, 0.0),  # d = r / 4 -> 0.75
            (hx + 0.05, 0.0, 0.0),  # far -> 0
            (hx + 0.012, 0.03 + 0.016, 0.0),  # edge region, d = 0.02 -> 0
            (0.0, 0.0, -0.02 - 0.005),  # d = r / 4 -> 0.75
            (0.0, 0.0, 0.0),  # centre -> 1
        ]
    )
    expected = [1.0, 0.5, 0.75, 0.0, 0.0, 0.75, 1.0]
    pose = random_object_pose(rng, 1)
    body = np.concatenate([rng.uniform(-0.2, 0.2, 3), random_quat(rng)])
    p_world = pose[0, :3] + quat_rotate(pose[0, 3:], local)
    offsets = quat_rotate(quat_conj(body[3:]), p_world - body[:3])
    body_q = np.stack([np.concatenate([rng.uniform(-0.2, 0.2, 3), random_quat(rng)]), body])[None]
    sensor = VoxelSensor(1, offsets, r, 1, DEVICE)
    occ = sensor(torch.tensor(body_q, dtype=torch.float32), objects(OBJ_BOX, BOX_HALF, pose))
    np.testing.assert_allclose(occ.numpy()[0], expected, atol=1e-4)


def _zero_pose_body_q(spec, wrist_pose):
    """(N, 18, 7) world body poses of the hand at its zero pose under wrist poses (N, 7)."""
    n = len(wrist_pose)
    pos = wrist_pose[:, None, :3] + quat_rotate(wrist_pose[:, None, 3:], spec.zero_body_pos_in_wrist)
    w, v = wrist_pose[:, None, 3:], spec.zero_body_rot_in_wrist[None]
    rot = np.concatenate(  # quaternion product w * v, xyzw
        [
            w[..., 3:] * v[..., :3] + v[..., 3:] * w[..., :3] + np.cross(w[..., :3], v[..., :3]),
            w[..., 3:] * v[..., 3:] - np.sum(w[..., :3] * v[..., :3], -1, keepdims=True),
        ],
        axis=-1,
    )
    return np.concatenate([pos, np.broadcast_to(rot, (n, 18, 4))], axis=2)


def test_gvs_and_lvs_on_the_real_tables_against_a_sphere():
    spec = load_hand_spec()
    rng = np.random.default_rng(6)
    n, radius = 3, 0.04
    wrist = np.concatenate([rng.uniform(-0.5, 0.5, (n, 3)), random_quat(rng, (n,))], axis=1)
    body_q = _zero_pose_body_q(spec, wrist)
    centre_in_wrist = spec.gvs_cells.mean(axis=0) + rng.uniform(-0.03, 0.03, (n, 3))
    centre = wrist[:, :3] + quat_rotate(wrist[:, 3:], centre_in_wrist)
    obj = objects(OBJ_ELLIPSOID, radius, np.concatenate([centre, random_quat(rng, (n,))], axis=1))
    bq = wp.array(body_q.astype(np.float32), dtype=wp.transform, device=DEVICE)  # (N, 18) Warp input
    for sensor, body, cells, cell_r in (
        (VoxelSensor.gvs(spec, n, DEVICE), np.zeros(450, int), spec.gvs_cells, spec.gvs_range),
        (VoxelSensor.lvs(spec, n, DEVICE), spec.lvs_cell_body, spec.lvs_cells, spec.lvs_cell_range),
    ):
        occ = sensor(bq, obj)
        assert occ.shape == (n, len(cells)) and occ.dtype == torch.float32
        c_world = body_q[:, body, :3] + quat_rotate(body_q[:, body, 3:], cells[None])
        d = np.maximum(np.linalg.norm(c_world - centre[:, None], axis=2) - radius, 0.0)
        expected = np.clip(1 - d / cell_r, 0, 1)
        np.testing.assert_allclose(occ.numpy(), expected, atol=1e-4)
        partial = (expected > 0) & (expected < 1)
        assert (expected == 1).any() and partial.any() and (expected == 0).any()


def test_outputs_are_preallocated_and_updated_in_place():
    spec = load_hand_spec()
    n = 3
    sensor = ClosestPointSensor.sense_points(spec, n, DEVICE)
    wrist = np.tile([0, 0, 0, 0, 0, 0, 1.0], (n, 1))
    body_q = torch.tensor(_zero_pose_body_q(spec, wrist), dtype=torch.float32)
    pose = torch.tensor([[-0.08, -0.04, 0.01, 0, 0, 0, 1.0]] * n)
    box = torch.full((n,), OBJ_BOX, dtype=torch.int32)
    obj = ObjectGeometry.from_torch(box, torch.full((n, 3), 0.03), pose)
    vec, normal, dist = sensor(body_q, obj)
    assert vec.shape == (n, 23, 3) and normal.shape == (n, 23, 3) and dist.shape == (n, 23)
    first = dist.clone()
    pose[:, 0] += 0.5  # moves the shared object pose in place
    vec2, _, dist2 = sensor(body_q, obj)
    assert vec2.data_ptr() == vec.data_ptr() and dist2.data_ptr() == dist.data_ptr()
    assert torch.all(dist2 > first + 0.3)
    np.testing.assert_allclose(np.linalg.norm(vec2.numpy(), axis=2), dist2.numpy(), atol=1e-6)


def test_world_selection_updates_only_the_selected_worlds():
    spec = load_hand_spec()
    n = 3
    cps, gvs = ClosestPointSensor.sense_points(spec, n, DEVICE), VoxelSensor.gvs(spec, n, DEVICE)
    wrist = np.tile([0, 0, 0, 0, 0, 0, 1.0], (n, 1))
    body_q = torch.tensor(_zero_pose_body_q(spec, wrist), dtype=torch.float32)
    centre = spec.gvs_cells.mean(axis=0)
    pose = torch.tensor([[*centre, 0, 0, 0, 1.0]] * n, dtype=torch.float32)
    obj = ObjectGeometry.from_torch(torch.full((n,), OBJ_ELLIPSOID, dtype=torch.int32), torch.full((n, 3), 0.04), pose)
    dist0, occ0 = cps(body_q, obj)[2].clone(), gvs(body_q, obj).clone()
    pose[:, 0] += 0.5  # every object moves; only world 1 is sensed again
    worlds = torch.tensor([False, True, False])
    dist1, occ1 = cps(body_q, obj, worlds)[2].clone(), gvs(body_q, obj, worlds).clone()
    assert torch.equal(dist1[[0, 2]], dist0[[0, 2]]) and torch.equal(occ1[[0, 2]], occ0[[0, 2]])
    assert torch.all(dist1[1] > dist0[1] + 0.2) and occ1[1].sum() < occ0[1].sum()
    torch.testing.assert_close(dist1[1], cps(body_q, obj)[2][1])  # same as sensing every world


@pytest.mark.parametrize(
    "obj_type, size",
    [(OBJ_ELLIPSOID, (0.05, 0.03, 0.02)), (OBJ_BOX, (0.05, 0.03, 0.02)), (OBJ_CYLINDER, (0.03, 0.0, 0.06))],
)
def test_voxel_bounding_sphere_shortcut_matches_the_surface_distance(obj_type, size):
    """Cells far from the object skip the surface query; every cell must still read
    clamp(1 - d / r, 0, 1) with d the closest-point sensor's distance (which never skips)."""
    rng = np.random.default_rng(11)
    cells = rng.uniform(-0.12, 0.12, (400, 3))
    r = rng.uniform(0.003, 0.03, 400)
    body_q = torch.tensor([[[0.0, 0, 0, 0, 0, 0, 1]]], dtype=torch.float32)
    obj = objects(obj_type, np.asarray(size), np.array([[0.0, 0, 0, 0, 0, 0, 1]]))
    occ = VoxelSensor(0, cells, r, 1, DEVICE)(body_q, obj).numpy()[0]
    dist = ClosestPointSensor(np.zeros(400, int), cells, 1, DEVICE)(body_q, obj)[2].numpy()[0]
    np.testing.assert_allclose(occ, np.clip(1 - dist / r, 0, 1), atol=1e-6)
    assert (occ == 0).sum() > 100 and ((occ > 0) & (occ < 1)).sum() > 5
