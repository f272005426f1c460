"""Warp kernels of the simulator's physics-step path (captured in a CUDA graph on GPU).

Array layouts: per-world 2D views, world index first. ``joint_q``/``joint_qd`` are (N, coords) and
(N, dofs) views of Newton's state; ``body_q``/``body_qd`` are (N, bodies). Newton conventions:
free-joint coordinates (p, q_xyzw) in the world frame; body twists (v_com_world, omega_world).
"""

from __future__ import annotations

import warp as wp

__all__ = ["accumulate_forces", "drive_roots"]


@wp.kernel
def drive_roots(
    substep: int,
    wrist_pos: wp.array2d(dtype=wp.vec3),
    wrist_rot: wp.array2d(dtype=wp.quat),
    wrist_lin_vel: wp.array2d(dtype=wp.vec3),
    wrist_ang_vel: wp.array2d(dtype=wp.vec3),
    hold_left: wp.array(dtype=wp.int32),
    hold_pose: wp.array(dtype=wp.transform),
    wrist_coord: int,
    wrist_dof: int,
    object_coord: int,
    object_dof: int,
    object_body: int,
    joint_q: wp.array2d(dtype=wp.float32),
    joint_qd: wp.array2d(dtype=wp.float32),
    body_q: wp.array2d(dtype=wp.transform),
    body_qd: wp.array2d(dtype=wp.spatial_vector),
):
    """Pose the kinematic wrist at this physics step's prescribed pose/velocity (world frame) and hold
    the object at its hold pose (zero velocity) while its hold timer [physics steps] runs."""
    w = wp.tid()
    p = wrist_pos[w, substep]
    q = wrist_rot[w, substep]
    v = wrist_lin_vel[w, substep]
    om = wrist_ang_vel[w, substep]
    for i in range(3):
        joint_q[w, wrist_coord + i] = p[i]
        joint_qd[w, wrist_dof + i] = v[i]
        joint_qd[w, wrist_dof + 3 + i] = om[i]
    for i in range(4):
        joint_q[w, wrist_coord + 3 + i] = q[i]
    body_q[w, 0] = wp.transform(p, q)
    body_qd[w, 0] = wp.spatial_vector(v, om)
    if hold_left[w] > 0:
        hold_left[w] = hold_left[w] - 1
        x = hold_pose[w]
        hp = wp.transform_get_translation(x)
        hq = wp.transform_get_rotation(x)
        for i in range(3):
            joint_q[w, object_coord + i] = hp[i]
            joint_qd[w, object_dof + i] = 0.0
            joint_qd[w, object_dof + 3 + i] = 0.0
        for i in range(4):
            joint_q[w, object_coord + 3 + i] = hq[i]
        body_q[w, object_body] = x
        body_qd[w, object_body] = wp.spatial_vector()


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
