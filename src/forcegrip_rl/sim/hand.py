"""The ForceGrip hand as a Newton articulation, built in code from :class:`~forcegrip_rl.assets.HandSpec`.

Bodies (per world, in this order): the wrist (a kinematic root; with a mass, the spec's 10 kg by
default, ``SolverMuJoCo`` keeps its free joint and holds it with a weld that keeps the velocity
written to it, so contacts and friction see the moving palm; a massless root becomes a MuJoCo mocap
body, which MuJoCo moves with zero velocity: a moving hand then brakes what it carries instead of
carrying it; see ``HandConfig.wrist_mass``) and the 17 joint child bones in joint order. Joints: one free joint wrist->world (its coordinates are
written by the simulator every physics step), then 17 finger joints: a revolute joint for 1-DoF joints
and a D6 joint with two angular axes for the 2-DoF ones, each axis along the joint frame's x (twist),
y (swingY) or z (swingZ), so DoF order is the spec's action order. A positive angle is a right-handed
rotation about the axis in the OVR frame; limits are relative to ForceGrip's flexed zero pose.
Colliders: the 19 capsules (4 palm capsules on the wrist, 15 phalanges); hand shapes never collide
with each other (every pair is filtered).
"""

from __future__ import annotations

from dataclasses import dataclass

import newton
import numpy as np
import warp as wp

from forcegrip_rl.assets import HandSpec

__all__ = ["HandConfig", "HandIndices", "add_hand"]

_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass
class HandConfig:
    """Drive and contact settings of the simulated hand.

    The Unity demo's literal drive (stiffness 30, damping 0.1 per degree-or-radian, unit unknown)
    diverges at 120 Hz with 10 g objects in MuJoCo; these defaults were found stable (see docs).
    """

    drive_ke: float = 3.0
    """PD stiffness of every finger DoF [N m / rad]."""
    drive_kd: float = 0.15
    """PD damping of every finger DoF [N m s / rad]."""
    armature: float = 1.0e-3
    """Joint armature (rotor inertia) of every finger DoF [kg m^2]; needed for a stable 120 Hz step."""
    joint_friction: float = 0.0
    """Dry friction of every finger DoF [N m] (the demo's 0.05 is in PhysX units; off by default)."""
    effort_limit: float = 10.0
    """Maximum drive torque of every finger DoF [N m]."""
    limit_ke: float = 1.0e3
    """Stiffness of the joint-limit constraint [N m / rad]."""
    limit_kd: float = 1.0e1
    """Damping of the joint-limit constraint [N m s / rad]."""
    friction: float = 1.0
    """Coulomb friction coefficient of the hand capsules (the demo's hand material: 1.0, combined by max)."""
    massless_link_mass: float = 1.0e-3
    """Mass of the two collider-less links (Thumb0, Pinky0) [kg]."""
    massless_link_inertia: float = 4.0e-8
    """Diagonal inertia of the two collider-less links [kg m^2] (a 1 g, 1 cm sphere)."""
    wrist_mass: float = 10.0
    """Mass of the wrist [kg] (the spec's; inertia from the palm capsules). It does not move the wrist,
    which follows the simulator's trajectory, but makes it a moving body for MuJoCo: its free joint is
    kept (6 DoFs more per world: 35) and contacts see the palm's velocity, so a moving hand carries an
    object by friction. 0: a MuJoCo mocap body (29 DoFs per world, cheaper), which MuJoCo moves with
    zero velocity - exact while the wrist is still (curriculum phases without wrist motion), wrong
    once it moves (a box on a palm sliding at 5 cm/s is left behind and falls)."""

    link_gravity: bool = False
    """Whether gravity pulls on the 17 finger links. The spec's links do not use gravity (Unity's
    ``useGravity: false``), so by default MuJoCo cancels their weight (``gravcomp`` 1); with it the
    fingers sag up to 0.3 deg from their targets under the default drives."""

    def __post_init__(self):
        positive = ("effort_limit", "massless_link_mass", "massless_link_inertia")
        non_negative = (
            "wrist_mass",
            "drive_ke",
            "drive_kd",
            "armature",
            "joint_friction",
            "limit_ke",
            "limit_kd",
            "friction",
        )
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"HandConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in non_negative:
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"HandConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class HandIndices:
    """Indices of one world's hand inside a builder (offsets before replication)."""

    wrist_body: int
    link_bodies: tuple[int, ...]
    wrist_joint: int
    finger_joints: tuple[int, ...]
    capsule_shapes: tuple[int, ...]


def _quat(xyzw) -> wp.quat:
    return wp.quat(*[float(v) for v in xyzw])


def _capsule_xform(start: np.ndarray, end: np.ndarray) -> tuple[wp.transform, float]:
    """Transform putting a z-aligned capsule between ``start`` and ``end``; returns (xform, half_height)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    centre = 0.5 * (start + end)
    z = axis / length
    q = wp.quat_between_vectors(wp.vec3(0.0, 0.0, 1.0), wp.vec3(*[float(v) for v in z]))
    return wp.transform(wp.vec3(*[float(v) for v in centre]), q), 0.5 * length


def _link_volume(spec: HandSpec, body: int) -> float:
    """Summed volume of ``body``'s capsules [m^3] (overlaps counted twice, as Newton adds each
    shape's mass), so that a density of mass / volume gives the link its mass."""
    c = np.flatnonzero(spec.capsule_body == body)
    r, length = spec.capsule_radius[c], np.linalg.norm(spec.capsule_end[c] - spec.capsule_start[c], axis=-1)
    return float(np.sum(np.pi * r**2 * (length + 4.0 / 3.0 * r)))


def _centre_at_origin(builder: newton.ModelBuilder, body: int) -> None:
    """Move ``body``'s centre of mass to its origin, its inertia carried there (parallel axes). For
    the wrist: a free joint's velocity is its centre of mass's (Newton), while the simulator writes
    the wrist origin's; with the centre of mass at the origin the two are the same, and a turning
    wrist moves its palm as the trajectory says. The wrist's mass properties move nothing else (it
    follows its trajectory)."""
    m = builder.body_mass[body]
    c = np.asarray(builder.body_com[body], dtype=np.float64)
    inertia = np.asarray(builder.body_inertia[body], dtype=np.float64).reshape(3, 3)
    inertia = inertia + m * (c @ c * np.eye(3) - np.outer(c, c))
    builder.body_com[body] = wp.vec3(0.0, 0.0, 0.0)
    builder.body_inertia[body] = wp.mat33(*inertia.ravel().tolist())
    if m > 0.0:
        builder.body_inv_inertia[body] = wp.mat33(*np.linalg.inv(inertia).ravel().tolist())


def add_hand(builder: newton.ModelBuilder, spec: HandSpec, cfg: HandConfig) -> HandIndices:
    """Add one hand at the zero pose, wrist at the world origin, to ``builder``'s current world.

    Link mass properties come from the capsules at a per-link density chosen so that each link has
    the spec's mass (Unity computes centre of mass and inertia from the colliders the same way); the
    wrist's is ``cfg.wrist_mass`` (see there).
    """
    n_bodies = spec.num_bodies
    if not cfg.link_gravity:  # the links' "mujoco:gravcomp" (registering twice is harmless)
        newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    body_ids = []
    wrist = builder.add_link(is_kinematic=True, label="Hand_WristRoot")
    body_ids.append(wrist)
    for b in range(1, n_bodies):
        pos = spec.zero_body_pos_in_wrist[b]
        rot = spec.zero_body_rot_in_wrist[b]
        link = builder.add_link(
            xform=wp.transform(wp.vec3(*[float(v) for v in pos]), _quat(rot)),
            label=spec.body_names[b],
            custom_attributes=None if cfg.link_gravity else {"mujoco:gravcomp": 1.0},
        )
        body_ids.append(link)

    capsule_shapes = []
    for c, name in enumerate(spec.capsule_names):
        b = int(spec.capsule_body[c])
        xform, half_height = _capsule_xform(spec.capsule_start[c], spec.capsule_end[c])
        radius = float(spec.capsule_radius[c])
        density = (cfg.wrist_mass if b == 0 else float(spec.body_mass[b])) / _link_volume(spec, b)
        shape_cfg = newton.ModelBuilder.ShapeConfig(density=density, mu=cfg.friction)
        capsule_shapes.append(
            builder.add_shape_capsule(
                body_ids[b], xform=xform, radius=radius, half_height=half_height, cfg=shape_cfg, label=name
            )
        )
    _centre_at_origin(builder, wrist)
    for b in range(1, n_bodies):
        if builder.body_mass[body_ids[b]] == 0.0:  # no collider: Thumb0, Pinky0
            i = cfg.massless_link_inertia
            builder.body_mass[body_ids[b]] = cfg.massless_link_mass
            builder.body_inv_mass[body_ids[b]] = 1.0 / cfg.massless_link_mass
            builder.body_inertia[body_ids[b]] = wp.mat33(i, 0.0, 0.0, 0.0, i, 0.0, 0.0, 0.0, i)
            builder.body_inv_inertia[body_ids[b]] = wp.mat33(1 / i, 0.0, 0.0, 0.0, 1 / i, 0.0, 0.0, 0.0, 1 / i)
    for a in range(len(capsule_shapes)):
        for b in range(a + 1, len(capsule_shapes)):
            builder.add_shape_collision_filter_pair(capsule_shapes[a], capsule_shapes[b])

    wrist_joint = builder.add_joint_free(parent=-1, child=wrist, label="wrist")
    finger_joints = []
    dof = 0
    for j, name in enumerate(spec.joint_names):
        axes = []
        for frame_axis in spec.joint_dof_axes[j]:
            axes.append(
                newton.ModelBuilder.JointDofConfig(
                    axis=_AXES[frame_axis],
                    limit_lower=float(spec.dof_lower[dof]),
                    limit_upper=float(spec.dof_upper[dof]),
                    limit_ke=cfg.limit_ke,
                    limit_kd=cfg.limit_kd,
                    target_ke=cfg.drive_ke,
                    target_kd=cfg.drive_kd,
                    armature=cfg.armature,
                    effort_limit=cfg.effort_limit,
                    friction=cfg.joint_friction,
                    actuator_mode=newton.JointTargetMode.POSITION_VELOCITY,
                )
            )
            dof += 1
        parent = body_ids[int(spec.joint_parent_body[j])]
        child = body_ids[j + 1]
        parent_xform = wp.transform(
            wp.vec3(*[float(v) for v in spec.joint_parent_pos[j]]), _quat(spec.joint_frame_parent[j])
        )
        child_xform = wp.transform(wp.vec3(0.0, 0.0, 0.0), _quat(spec.joint_frame_child[j]))
        if len(axes) == 1:
            jid = builder.add_joint_revolute(
                parent, child, parent_xform=parent_xform, child_xform=child_xform, axis=axes[0], label=name
            )
        else:
            jid = builder.add_joint_d6(
                parent, child, angular_axes=axes, parent_xform=parent_xform, child_xform=child_xform, label=name
            )
        finger_joints.append(jid)
    builder.add_articulation([wrist_joint, *finger_joints], label="hand")
    return HandIndices(
        wrist_body=wrist,
        link_bodies=tuple(body_ids[1:]),
        wrist_joint=wrist_joint,
        finger_joints=tuple(finger_joints),
        capsule_shapes=tuple(capsule_shapes),
    )
