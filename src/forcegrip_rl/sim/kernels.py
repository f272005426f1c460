"""Warp kernels of the simulator: the physics-step path (captured in a CUDA graph on GPU), the
wrist-frame outputs, and the start of new episodes (one thread per world, only masked worlds written).

Array layouts: per-world 2D views, world index first. ``joint_q``/``joint_qd`` are (N, coords) and
(N, dofs) views of Newton's state; ``body_q``/``body_qd`` are (N, bodies). Newton conventions:
free-joint coordinates (p, q_xyzw) in the world frame; body twists (v_com_world, omega_world).
"""

from __future__ import annotations

import warp as wp

from forcegrip_rl.sensors.geometry import object_surface
from forcegrip_rl.sim.objects import ObjectSampling, bounding_radius, object_inertia, sample_object, unit_quat

__all__ = [
    "HandClearance",
    "MujocoObjectArrays",
    "ObjectHold",
    "ObjectShapes",
    "WristTrack",
    "accumulate_forces",
    "clear_hand",
    "drive_roots",
    "hand_clearance",
    "hand_frame_outputs",
    "integrate_wrist",
    "quat_from_rotvec",
    "start_episodes",
    "write_object_shapes",
]


@wp.struct
class WristTrack:
    """The decision's prescribed wrist trajectory, one entry per physics step (world frame: position
    [m], orientation, linear [m/s] and angular [rad/s] velocity), and the wrist's free joint in the
    state (coordinate and DoF offsets within a world)."""

    pos: wp.array2d(dtype=wp.vec3)
    rot: wp.array2d(dtype=wp.quat)
    lin_vel: wp.array2d(dtype=wp.vec3)
    ang_vel: wp.array2d(dtype=wp.vec3)
    coord: int
    dof: int


@wp.struct
class ObjectHold:
    """The object's hold: timer [physics steps] and pose (world frame) per world, where the object
    sits in the state (coordinate / DoF offsets, Newton body) and in MuJoCo (weld equality, body,
    first DoF), the mass scale while held, the contact mass [kg] (<= 0: its own mass), and each
    world's own mass [kg] and principal inertia [kg m^2]."""

    hold_left: wp.array(dtype=wp.int32)
    hold_pose: wp.array(dtype=wp.transform)
    coord: int
    dof: int
    body: int
    weld: int
    mj_body: int
    mj_dof: int
    hold_mass_scale: float
    contact_mass: float
    mass: wp.array(dtype=wp.float32)
    inertia: wp.array(dtype=wp.vec3)


@wp.struct
class MujocoObjectArrays:
    """The MuJoCo Warp model and data arrays the step kernel writes for the object (per world):
    equality activity, body mass and inertia, and the contact regularisation weights."""

    eq_active: wp.array2d(dtype=wp.bool)
    body_mass: wp.array2d(dtype=wp.float32)
    body_inertia: wp.array2d(dtype=wp.vec3)
    body_invweight: wp.array2d(dtype=wp.vec2)
    dof_invweight: wp.array2d(dtype=wp.float32)


@wp.kernel
def drive_roots(
    substep: int,
    wrist: WristTrack,
    obj: ObjectHold,
    mj: MujocoObjectArrays,
    joint_q: wp.array2d(dtype=wp.float32),
    joint_qd: wp.array2d(dtype=wp.float32),
    body_q: wp.array2d(dtype=wp.transform),
    body_qd: wp.array2d(dtype=wp.spatial_vector),
    body_f: wp.array2d(dtype=wp.spatial_vector),
    gravity: wp.vec3,
):
    """Pose the kinematic wrist at this physics step's prescribed pose/velocity (world frame) and hold
    the object while its hold timer [physics steps] runs: pose reset to the hold pose with zero
    velocity, its weld equality ``obj.weld`` active, its MuJoCo mass and inertia scaled by
    ``obj.hold_mass_scale`` (so fingers cannot push it, as a kinematic body) and its weight cancelled
    by an external force (world frame, N). Once the timer is over the weld is off and the object's own
    mass properties (kg, kg m^2) are back. The object's contact weights (``body_invweight0``,
    ``dof_invweight0``) come from ``obj.contact_mass`` [kg] held or not (<= 0: the current mass)."""
    w = wp.tid()
    p = wrist.pos[w, substep]
    q = wrist.rot[w, substep]
    v = wrist.lin_vel[w, substep]
    om = wrist.ang_vel[w, substep]
    for i in range(3):
        joint_q[w, wrist.coord + i] = p[i]
        joint_qd[w, wrist.dof + i] = v[i]
        joint_qd[w, wrist.dof + 3 + i] = om[i]
    for i in range(4):
        joint_q[w, wrist.coord + 3 + i] = q[i]
    body_q[w, 0] = wp.transform(p, q)
    body_qd[w, 0] = wp.spatial_vector(v, om)
    held = obj.hold_left[w] > 0
    mj.eq_active[w, obj.weld] = held
    scale = float(1.0)
    if held:
        scale = obj.hold_mass_scale
    m = obj.mass[w] * scale
    inertia = obj.inertia[w] * scale
    mj.body_mass[w, obj.mj_body] = m
    mj.body_inertia[w, obj.mj_body] = inertia
    # contact regularisation weights: from contact_mass (same while held and after), else the true mass
    cm = m
    if obj.contact_mass > 0.0:
        cm = obj.contact_mass
    ci = inertia * (cm / m)
    rot = (1.0 / ci[0] + 1.0 / ci[1] + 1.0 / ci[2]) / 3.0
    mj.body_invweight[w, obj.mj_body] = wp.vec2(1.0 / cm, rot)
    for i in range(3):
        mj.dof_invweight[w, obj.mj_dof + i] = 1.0 / cm
        mj.dof_invweight[w, obj.mj_dof + 3 + i] = rot
    body_f[w, obj.body] = wp.spatial_vector(-m * gravity * wp.where(held, 1.0, 0.0), wp.vec3())
    if held:
        obj.hold_left[w] = obj.hold_left[w] - 1
        x = obj.hold_pose[w]
        hp = wp.transform_get_translation(x)
        hq = wp.transform_get_rotation(x)
        for i in range(3):
            joint_q[w, obj.coord + i] = hp[i]
            joint_qd[w, obj.dof + i] = 0.0
            joint_qd[w, obj.dof + 3 + i] = 0.0
        for i in range(4):
            joint_q[w, obj.coord + 3 + i] = hq[i]
        body_q[w, obj.body] = x
        body_qd[w, obj.body] = wp.spatial_vector()


@wp.kernel
def accumulate_forces(
    sensed: wp.array(dtype=wp.vec3),
    per_world: int,
    force_sum: wp.array2d(dtype=wp.vec3),
):
    """Add this physics step's per-capsule contact force [N, world frame] (sensor rows world-major,
    ``per_world`` capsules each) to the decision's running sum (N, capsules)."""
    i = wp.tid()
    w = i // per_world
    k = i - w * per_world
    force_sum[w, k] = force_sum[w, k] + sensed[i]


@wp.kernel
def hand_frame_outputs(
    body_q: wp.array2d(dtype=wp.transform),
    body_qd: wp.array2d(dtype=wp.spatial_vector),
    force_sum: wp.array2d(dtype=wp.vec3),
    tip_body: wp.array(dtype=wp.int32),
    tip_offset: wp.array(dtype=wp.vec3),
    object_body: int,
    gravity: wp.vec3,
    inv_substeps: float,
    force_cap: float,
    kgf: float,
    joint_pos: wp.array2d(dtype=wp.vec3),
    tip_pos: wp.array2d(dtype=wp.vec3),
    link_vel: wp.array2d(dtype=wp.vec3),
    contact_force: wp.array2d(dtype=wp.vec3),
    object_pos: wp.array(dtype=wp.vec3),
    object_quat: wp.array(dtype=wp.quat),
    gravity_dir: wp.array(dtype=wp.vec3),
    grip_kgf: wp.array(dtype=wp.float32),
):
    """Per world, everything in the wrist frame (rotation of body 0, origin at its position): link
    origins (N, L) [m] and linear velocities (N, L) [m/s] of bodies 1..L, fingertip points (N, T)
    [m] (``tip_offset`` in body ``tip_body``), the object's position [m] and rotation (xyzw), gravity
    [m/s^2], and the decision-mean contact force per collider (N, C) [N], ``force_sum *
    inv_substeps`` with its magnitude capped at ``force_cap``; ``grip_kgf`` = sum of the capped
    magnitudes / ``kgf`` (N per kgf)."""
    w = wp.tid()
    wrist = body_q[w, 0]
    origin = wp.transform_get_translation(wrist)
    rot = wp.transform_get_rotation(wrist)
    for i in range(joint_pos.shape[1]):
        joint_pos[w, i] = wp.quat_rotate_inv(rot, wp.transform_get_translation(body_q[w, i + 1]) - origin)
        link_vel[w, i] = wp.quat_rotate_inv(rot, wp.spatial_top(body_qd[w, i + 1]))
    for k in range(tip_pos.shape[1]):
        tip = wp.transform_point(body_q[w, tip_body[k]], tip_offset[k])
        tip_pos[w, k] = wp.quat_rotate_inv(rot, tip - origin)
    obj = body_q[w, object_body]
    object_pos[w] = wp.quat_rotate_inv(rot, wp.transform_get_translation(obj) - origin)
    object_quat[w] = wp.quat_inverse(rot) * wp.transform_get_rotation(obj)
    gravity_dir[w] = wp.quat_rotate_inv(rot, gravity)
    total = float(0.0)
    for c in range(contact_force.shape[1]):
        f = wp.quat_rotate_inv(rot, force_sum[w, c] * inv_substeps)
        f = f * wp.min(force_cap / wp.max(wp.length(f), 1.0e-12), 1.0)
        contact_force[w, c] = f
        total += wp.length(f)
    grip_kgf[w] = total / kgf


@wp.func
def quat_from_rotvec(r: wp.vec3):
    """Unit quaternion (xyzw) of the rotation vector ``r`` [rad] (series near 0)."""
    angle = wp.length(r)
    k = wp.where(angle > 1.0e-8, wp.sin(0.5 * angle) / wp.max(angle, 1.0e-12), 0.5 - angle * angle / 48.0)
    return wp.quat(r[0] * k, r[1] * k, r[2] * k, wp.cos(0.5 * angle))


@wp.kernel
def integrate_wrist(
    lin_acc: wp.array2d(dtype=wp.vec3),
    ang_acc: wp.array2d(dtype=wp.vec3),
    moving: wp.array(dtype=wp.uint8),
    body_q: wp.array2d(dtype=wp.transform),
    dt: float,
    lin_vel: wp.array(dtype=wp.vec3),
    ang_vel: wp.array(dtype=wp.vec3),
    traj_pos: wp.array2d(dtype=wp.vec3),
    traj_rot: wp.array2d(dtype=wp.quat),
    traj_lin_vel: wp.array2d(dtype=wp.vec3),
    traj_ang_vel: wp.array2d(dtype=wp.vec3),
):
    """Semi-implicit Euler of the wrist over the S physics steps of a decision (world frame): from
    the current wrist pose (body 0), velocities [m/s, rad/s] gain ``acc * dt`` where ``moving``,
    then pose advances by ``v * dt`` and ``exp(omega * dt)``. Writes the per-step trajectory (N, S)
    and the final velocities (in place). Launch dim N."""
    w = wp.tid()
    x = body_q[w, 0]
    p = wp.transform_get_translation(x)
    q = wp.transform_get_rotation(x)
    v = lin_vel[w]
    om = ang_vel[w]
    move = moving[w] != wp.uint8(0)
    for s in range(traj_pos.shape[1]):
        if move:
            v = v + lin_acc[w, s] * dt
            om = om + ang_acc[w, s] * dt
        p = p + v * dt
        q = wp.normalize(quat_from_rotvec(om * dt) * q)
        traj_pos[w, s] = p
        traj_rot[w, s] = q
        traj_lin_vel[w, s] = v
        traj_ang_vel[w, s] = om
    lin_vel[w] = v
    ang_vel[w] = om


@wp.struct
class EpisodeStart:
    """Constants of a new episode: state layout (per-world coordinate / DoF offsets), initial hand
    pose and its noise, the hold, and the object draw."""

    objects: ObjectSampling
    variant_of_type: wp.array(dtype=wp.int32)
    init_pose: wp.array(dtype=float)
    dof_lower: wp.array(dtype=float)
    dof_upper: wp.array(dtype=float)
    noise: float
    random_wrist_rotation: int
    wrist_rotation: wp.quat
    hold_steps: int
    wrist_coord: int
    object_coord: int
    finger_coord: int
    finger_dof: int
    articulations: int


@wp.kernel
def start_episodes(
    c: EpisodeStart,
    mask: wp.array(dtype=wp.bool),
    pick: wp.array(dtype=wp.int32),
    uniform: wp.array2d(dtype=float),
    normal: wp.array2d(dtype=float),
    joint_q: wp.array2d(dtype=float),
    joint_qd: wp.array2d(dtype=float),
    target_q: wp.array2d(dtype=float),
    target_qd: wp.array2d(dtype=float),
    hold_pose: wp.array(dtype=wp.transform),
    hold_left: wp.array(dtype=wp.int32),
    variant: wp.array(dtype=wp.int32),
    object_type: wp.array(dtype=wp.int64),
    object_size: wp.array(dtype=wp.vec3),
    object_spawn_pos: wp.array(dtype=wp.vec3),
    wrist_pos: wp.array2d(dtype=wp.vec3),
    wrist_rot: wp.array2d(dtype=wp.quat),
    wrist_lin_vel: wp.array2d(dtype=wp.vec3),
    wrist_ang_vel: wp.array2d(dtype=wp.vec3),
    qacc_warmstart: wp.array2d(dtype=float),
    qacc: wp.array2d(dtype=float),
    cvel: wp.array2d(dtype=wp.spatial_vector),
    force_sum: wp.array2d(dtype=wp.vec3),
    fk_mask: wp.array(dtype=wp.bool),
    diverged: wp.array(dtype=wp.bool),
    last_delta: wp.array2d(dtype=float),
    dof_acc: wp.array2d(dtype=float),
):
    """New episodes in the worlds where ``mask`` is set: object (type ``pick``, draws ``uniform``
    (N, 29) = scale 3 | offset 3 | hand-pose noise 23, ``normal`` (N, 8) = object | wrist rotation),
    wrist at the origin with a random rotation (world frame), noisy initial hand pose and targets,
    zero velocities and warm starts, the object held at its spawn pose (world frame), the wrist
    trajectory holding still, per-decision accumulators cleared. ``variant`` gets the object's
    Newton variant index in reset worlds and -1 elsewhere (``select_body_variants`` skips -1);
    ``fk_mask`` marks the reset worlds' articulations."""
    w = wp.tid()
    for a in range(c.articulations):
        fk_mask[w * c.articulations + a] = mask[w]
    if not mask[w]:
        variant[w] = -1
        return
    u_scale = wp.vec3(uniform[w, 0], uniform[w, 1], uniform[w, 2])
    u_offset = wp.vec3(uniform[w, 3], uniform[w, 4], uniform[w, 5])
    n_obj = wp.vec4(normal[w, 0], normal[w, 1], normal[w, 2], normal[w, 3])
    obj_type, size, pos, quat = sample_object(c.objects, pick[w], u_scale, u_offset, n_obj)
    wrist_q = c.wrist_rotation
    if c.random_wrist_rotation != 0:
        wrist_q = unit_quat(wp.vec4(normal[w, 4], normal[w, 5], normal[w, 6], normal[w, 7]))
    obj_p = wp.quat_rotate(wrist_q, pos)
    obj_q = wrist_q * quat

    wc, oc, fc = c.wrist_coord, c.object_coord, c.finger_coord
    for k in range(3):
        joint_q[w, wc + k] = 0.0  # the wrist starts at the origin
        joint_q[w, oc + k] = obj_p[k]
    for k in range(4):
        joint_q[w, wc + 3 + k] = wrist_q[k]
        joint_q[w, oc + 3 + k] = obj_q[k]
    for j in range(23):
        q0 = c.init_pose[j] + (2.0 * uniform[w, 6 + j] - 1.0) * c.noise
        q0 = wp.clamp(q0, c.dof_lower[j], c.dof_upper[j])
        joint_q[w, fc + j] = q0
        target_q[w, fc + j] = q0
        target_qd[w, c.finger_dof + j] = 0.0
        last_delta[w, j] = 0.0
        dof_acc[w, j] = 0.0
    for k in range(joint_qd.shape[1]):
        joint_qd[w, k] = 0.0
    # a fresh episode starts without the solver's warm start of the previous one
    for k in range(qacc.shape[1]):
        qacc_warmstart[w, k] = 0.0
        qacc[w, k] = 0.0
    # MuJoCo's body velocities of the new state (all at rest): the step reads them before it
    # recomputes them (a diverged world's NaN stayed there and came back after its reset)
    for b in range(cvel.shape[1]):
        cvel[w, b] = wp.spatial_vector()
    for s in range(wrist_pos.shape[1]):
        wrist_pos[w, s] = wp.vec3(0.0)
        wrist_rot[w, s] = wrist_q
        wrist_lin_vel[w, s] = wp.vec3(0.0)
        wrist_ang_vel[w, s] = wp.vec3(0.0)
    for k in range(force_sum.shape[1]):
        force_sum[w, k] = wp.vec3(0.0)
    hold_pose[w] = wp.transform(obj_p, obj_q)
    hold_left[w] = c.hold_steps
    variant[w] = c.variant_of_type[obj_type]
    object_type[w] = wp.int64(obj_type)
    object_size[w] = size
    object_spawn_pos[w] = pos
    diverged[w] = False


@wp.struct
class ObjectShapes:
    """Where a world's object collider and body sit in Newton's model (shape and body rows per
    world, the object's offsets), its mass [kg] and a mesh object's principal inertia [kg m^2], and
    the model arrays the reset writes (collider scale, broad-phase radius and AABB; body mass
    properties)."""

    shapes_per_world: int
    object_shape: int
    bodies_per_world: int
    object_body: int
    mass: float
    mesh_inertia: wp.vec3
    shape_scale: wp.array(dtype=wp.vec3)
    shape_radius: wp.array(dtype=float)
    aabb_lower: wp.array(dtype=wp.vec3)
    aabb_upper: wp.array(dtype=wp.vec3)
    body_mass: wp.array(dtype=float)
    body_inv_mass: wp.array(dtype=float)
    body_inertia: wp.array(dtype=wp.mat33)
    body_inv_inertia: wp.array(dtype=wp.mat33)
    body_com: wp.array(dtype=wp.vec3)


@wp.kernel
def write_object_shapes(
    c: ObjectShapes,
    mask: wp.array(dtype=wp.bool),
    object_type: wp.array(dtype=wp.int64),
    object_size: wp.array(dtype=wp.vec3),
):
    """Rescale the object's collider (Newton scale, broad-phase radius and half AABB) and set its
    mass properties (``c.mass`` [kg], solid-body inertia, centre of mass at the origin) in the masked
    worlds; run after ``select_body_variants``, which resets them to the variant's."""
    w = wp.tid()
    if not mask[w]:
        return
    t = int(object_type[w])
    size = object_size[w]
    scale = size
    if t == 2:
        scale = wp.vec3(size[0], size[2], 0.0)  # Newton cylinder scale: (radius, half height)
    if t == 3:
        scale = wp.vec3(1.0)
    r = w * c.shapes_per_world + c.object_shape
    c.shape_scale[r] = scale
    c.shape_radius[r] = bounding_radius(t, size)
    c.aabb_lower[r] = -size
    c.aabb_upper[r] = size
    b = w * c.bodies_per_world + c.object_body
    inertia = object_inertia(t, size, c.mass, c.mesh_inertia)
    c.body_mass[b] = c.mass
    c.body_inv_mass[b] = 1.0 / c.mass
    c.body_inertia[b] = wp.diag(inertia)
    c.body_inv_inertia[b] = wp.diag(wp.cw_div(wp.vec3(1.0), inertia))
    c.body_com[b] = wp.vec3(0.0)


@wp.struct
class HandClearance:
    """Constants of the spawn clearance: the hand's capsules (body index in a world, pose in that
    body, radius and half height along local z [m]), the margin [m] every capsule keeps from a new
    object, and the search along the wrist's -y axis (step and number of steps [m])."""

    body: wp.array(dtype=wp.int32)
    xform: wp.array(dtype=wp.transform)
    radius: wp.array(dtype=float)
    half_height: wp.array(dtype=float)
    margin: float
    step: float
    max_steps: int
    mesh: wp.uint64


@wp.func
def hand_clearance(
    c: HandClearance, body_q: wp.array2d(dtype=wp.transform), w: int, obj: wp.transform, obj_type: int, size: wp.vec3
):
    """Smallest distance [m] between the surface of any hand capsule of world ``w`` (pose from
    ``body_q``, world frame) and the object of ``obj_type``/``size`` at pose ``obj`` (world frame):
    sampled at 7 points along each capsule axis, negative when a capsule is inside the object."""
    clearance = float(1.0e9)
    to_object = wp.transform_inverse(obj)
    for k in range(c.body.shape[0]):
        x = to_object * body_q[w, c.body[k]] * c.xform[k]  # capsule frame -> object frame
        for i in range(7):
            p = wp.transform_point(x, wp.vec3(0.0, 0.0, c.half_height[k] * (float(i) / 3.0 - 1.0)))
            s = object_surface(p, obj_type, size, c.mesh, 1.0)
            clearance = wp.min(clearance, s.sdf - c.radius[k])
    return clearance


@wp.kernel
def clear_hand(
    c: HandClearance,
    mask: wp.array(dtype=wp.bool),
    object_type: wp.array(dtype=wp.int64),
    object_size: wp.array(dtype=wp.vec3),
    wrist_coord: int,
    object_coord: int,
    object_body: int,
    joint_q: wp.array2d(dtype=float),
    body_q: wp.array2d(dtype=wp.transform),
    hold_pose: wp.array(dtype=wp.transform),
    object_spawn_pos: wp.array(dtype=wp.vec3),
    unclear: wp.array(dtype=wp.int32),
):
    """Move each new object (masked worlds) along the wrist's -y axis (away from the palm), in steps
    of ``c.step``, until every hand capsule of the episode's initial pose (``body_q`` after forward
    kinematics) is at least ``c.margin`` from its surface; writes the object's coordinates, body
    pose, hold pose (world frame) and spawn position (wrist frame). A world whose search ends
    without clearance (the object left at the search's end) counts one in ``unclear``. Run after FK
    of the reset worlds."""
    w = wp.tid()
    if not mask[w]:
        return
    t = int(object_type[w])
    size = object_size[w]
    wrist_q = wp.quat(
        joint_q[w, wrist_coord + 3],
        joint_q[w, wrist_coord + 4],
        joint_q[w, wrist_coord + 5],
        joint_q[w, wrist_coord + 6],
    )
    wrist_p = wp.vec3(joint_q[w, wrist_coord], joint_q[w, wrist_coord + 1], joint_q[w, wrist_coord + 2])
    down = wp.quat_rotate(wrist_q, wp.vec3(0.0, -1.0, 0.0))
    x = hold_pose[w]
    p0 = wp.transform_get_translation(x)
    q = wp.transform_get_rotation(x)
    p = p0
    clear = bool(False)
    for k in range(c.max_steps):
        p = p0 + down * (c.step * float(k))
        if hand_clearance(c, body_q, w, wp.transform(p, q), t, size) >= c.margin:
            clear = True
            break
    if not clear:
        unclear[w] = unclear[w] + 1
    x = wp.transform(p, q)
    for i in range(3):
        joint_q[w, object_coord + i] = p[i]
    body_q[w, object_body] = x
    hold_pose[w] = x
    object_spawn_pos[w] = wp.quat_rotate_inv(wrist_q, p - wrist_p)
