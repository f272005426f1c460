"""Batched ForceGrip hand simulator: N independent worlds (hand + one object each) on Newton's
``SolverMuJoCo`` (mujoco_warp) with Newton's collision pipeline, CPU or CUDA.

One *decision* (30 Hz) = ``substeps`` (4) physics steps of ``physics_dt`` (1/120 s). Per world:
- the wrist is a kinematic root following a pose/velocity per physics step (world frame), written
  into :attr:`HandSimulator.wrist_traj` by the caller before :meth:`step` (else it holds still);
- the 23 finger DoFs are PD-driven to targets; an action is the change of each target, limited to
  ``+-max_delta_deg`` per decision and to the joint limits;
- the object is held at its spawn pose (kinematic, like resting on a table) for ``hold_time`` after
  each reset, then released (the "table" is removed);
- outputs (torch tensors on the simulator's device, wrist frame unless named ``_w``) are refreshed
  after every :meth:`step` and :meth:`reset`.

Gravity is -z in the world frame. All worlds sit at the world origin (Newton worlds never collide
with each other).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import newton
import numpy as np
import torch
import warp as wp
from newton.sensors import SensorContact

from forcegrip_rl.assets import HandSpec, load_hand_spec
from forcegrip_rl.sim import kernels, newton_adapter
from forcegrip_rl.sim.hand import HandConfig, add_hand
from forcegrip_rl.sim.objects import OBJECT_TYPES, ObjectConfig, add_object, object_sampling, warp_mesh

__all__ = ["INITIAL_POSES", "ContactOverflowError", "HandSimulator", "PhysicsConfig", "SimConfig", "initial_pose"]

GRAVITY = 9.81
"""Gravity magnitude [m/s^2]; 1 kgf = GRAVITY N."""


_QUALITY_BITS = 16 | 64 | 256 | 512 | 1024 | 32
"""MuJoCo Warp overflow bits that report solver/collision iteration limits (CCD, contact matching,
EPA horizon, ITERATIONS, LS_ITERATIONS, HFIELD), not dropped contacts or constraints."""


class ContactOverflowError(RuntimeError):
    """The collision pipeline or the MuJoCo solver ran out of contact/constraint buffer space."""


@dataclass
class PhysicsConfig:
    """Physics settings of every world (what a recipe's ``env.sim`` holds): :class:`SimConfig` less
    the batch (worlds, device, seed). Every field is validated in ``__post_init__``."""

    physics_dt: float = 1.0 / 120.0
    """Physics step [s] (ForceGrip: 120 Hz)."""
    substeps: int = 4
    """Physics steps per decision (ForceGrip: 4, i.e. 30 Hz decisions)."""
    hold_time: float = 0.5
    """Time after a reset during which the object is held kinematic [s]."""
    max_delta_deg: float = 5.0
    """Largest change of a DoF's PD target per decision [deg]."""
    target_velocity: bool = True
    """Drive each DoF's velocity target with the applied target change / decision_dt (the Unity demo
    uses the unclamped change: the two differ only while a target sits at its joint limit)."""
    initial_pose: str = "ready"
    """Hand pose at reset: "ready" (the open pose with the thumb swung out of the palmar space:
    Thumb1.twist and Thumb1.z at their upper limits, so an object can start close to the palm and
    the thumb closes over it), "open" (the flat OVR bind pose projected on the DoF axes) or "zero"
    (ForceGrip's flexed zero pose, whose fingers fill the space in front of the palm)."""
    initial_noise_deg: float = 5.0
    """Uniform noise added to each DoF's initial angle (and target) at reset [deg]."""
    random_wrist_rotation: bool = True
    """Draw a uniformly random wrist orientation (world frame) at each reset."""
    wrist_rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """The wrist orientation at each reset when ``random_wrist_rotation`` is off (world frame, x y z w
    quaternion, normalised here; e.g. palm up, the palm's normal -y turned to +z:
    ``(-0.7071, 0, 0, 0.7071)``)."""
    force_cap: float = 98.1
    """Magnitude cap of each collider's decision-mean contact force [N] (10 kgf)."""
    rigid_gap: float = 0.004
    """Contact detection gap [m] (Newton's default 0.1 m is far too large for a hand)."""
    contacts_per_world: int | None = None
    """Contact buffer size per world (Newton pipeline and MuJoCo nconmax); overflow is reported.
    None: 64 for primitive objects (measured peak about 20 per world at full closure), 256 when the
    objects include a mesh (measured peaks 45-70 per world for 1-4k-triangle meshes, up to 300 seen)."""
    njmax: int | None = None
    """MuJoCo constraint rows per world; None lets Newton estimate it."""
    solver_iterations: int = 20
    """MuJoCo solver iterations."""
    ls_iterations: int = 10
    """MuJoCo line-search iterations."""
    cone: str = "elliptic"
    """Friction cone ("elliptic" or "pyramidal")."""
    jacobian: str = "dense"
    """MuJoCo's constraint Jacobian: "dense", "sparse" or "auto" (MuJoCo Warp: sparse above 32 DoFs; a
    world has 35 with a moving wrist, ``HandConfig.wrist_mass``). Dense keeps every world's dynamics
    independent of the batch's size (bit for bit on the CPU; sparse differs in the last bits)."""
    impratio: float = 1.0
    """MuJoCo's ratio of frictional to normal constraint impedance (elliptic cones): above 1 friction is
    stiffer than the normal force, so a static grip creeps less (slip without a larger coefficient)."""
    on_overflow: str = "raise"
    """What a contact/constraint buffer overflow does: "raise" (ContactOverflowError) or "warn"."""
    overflow_check_every: int = 30
    """Check the (accumulated) overflow flags every this many decisions (a host sync)."""
    check_actions: bool = True
    """Reject non-finite actions with a ValueError (a host sync per decision)."""
    hold_mass_scale: float = 100.0
    """While held, the object's MuJoCo mass and inertia are this many times its own (and its weld is
    on), so it behaves as a kinematic body without a model notification per hold and release."""
    spawn_clearance: float | None = 0.003
    """Least distance [m] between a new object and every hand capsule in the episode's initial pose:
    the object is moved along the wrist's -y axis (away from the palm) in 1 mm steps until it holds
    (up to 20 cm), so no finger or palm starts inside or touching the object. None: no clearance."""
    contact_mass: float | None = 1.0
    """Mass [kg] from which the object's contact regularisation is computed (MuJoCo's
    ``body_invweight0`` / ``dof_invweight0`` of the object, inertia scaled alike), held or released;
    None uses the object's true (held: scaled) mass. The dynamics always use the true mass. MuJoCo
    softens a contact in proportion to the inverse weight of its bodies, so with a 10 g object's own
    weights a finger sinks in instead of pushing (full closure about 1 kgf); see docs/choices.md."""
    cuda_graph: bool = True
    """Capture the decision's physics steps in a CUDA graph (CUDA only; an odd ``substeps`` ends a
    decision in the other state buffer, so it keeps two graphs, one per start buffer;
    ``benchmarks/cuda_graph_check.py`` compares the graphs with plain launches)."""
    hand: HandConfig = field(default_factory=HandConfig)
    object: ObjectConfig = field(default_factory=ObjectConfig)

    def __post_init__(self):
        if not (self.physics_dt > 0.0 and self.substeps >= 1):
            raise ValueError("SimConfig.physics_dt must be > 0 and substeps >= 1")
        if self.initial_pose not in INITIAL_POSES:
            raise ValueError(f"SimConfig.initial_pose must be one of {INITIAL_POSES}, got {self.initial_pose!r}")
        if self.on_overflow not in ("raise", "warn"):
            raise ValueError(f"SimConfig.on_overflow must be 'raise' or 'warn', got {self.on_overflow!r}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"SimConfig.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.jacobian not in ("dense", "sparse", "auto"):
            raise ValueError(f"SimConfig.jacobian must be 'dense', 'sparse' or 'auto', got {self.jacobian!r}")
        if (
            (self.contacts_per_world is not None and self.contacts_per_world < 1)
            or self.solver_iterations < 1
            or self.ls_iterations < 1
            or not self.impratio > 0.0
        ):
            raise ValueError(
                "SimConfig.contacts_per_world, solver_iterations and ls_iterations must be >= 1, impratio > 0"
            )
        if self.max_delta_deg <= 0.0 or self.force_cap <= 0.0 or self.hold_time < 0.0:
            raise ValueError("SimConfig.max_delta_deg and force_cap must be > 0, hold_time >= 0")
        if self.spawn_clearance is not None and not self.spawn_clearance >= 0.0:
            raise ValueError(f"SimConfig.spawn_clearance must be >= 0 [m], got {self.spawn_clearance}")
        if self.contact_mass is not None and not self.contact_mass > 0.0:
            raise ValueError(f"SimConfig.contact_mass must be > 0 [kg] or None, got {self.contact_mass}")
        if not self.hold_mass_scale > 0.0:
            raise ValueError(f"SimConfig.hold_mass_scale must be > 0, got {self.hold_mass_scale}")
        if self.overflow_check_every < 1:
            raise ValueError(
                f"SimConfig.overflow_check_every must be >= 1 [decisions], got {self.overflow_check_every}"
            )
        if not self.rigid_gap >= 0.0:
            raise ValueError(f"SimConfig.rigid_gap must be >= 0 [m], got {self.rigid_gap}")
        q = np.asarray(self.wrist_rotation, dtype=float)
        if q.shape != (4,) or not np.isfinite(q).all() or not np.linalg.norm(q) > 1e-6:
            raise ValueError(
                f"SimConfig.wrist_rotation must be 4 finite numbers (x y z w), not zero, got {self.wrist_rotation}"
            )
        self.wrist_rotation = tuple(float(v) for v in q / np.linalg.norm(q))

    @property
    def decision_dt(self) -> float:
        return self.physics_dt * self.substeps


@dataclass
class SimConfig(PhysicsConfig):
    """Physics settings and the batch of one :class:`HandSimulator`."""

    num_worlds: int = 4
    """Number of parallel worlds N."""
    device: str = "cpu"
    """Warp/torch device: "cpu" or "cuda" / "cuda:K"."""
    seed: int = 0
    """Seed of the simulator's own random draws (objects, wrist rotation, initial hand pose)."""
    episode_group: int = 1
    """Worlds in consecutive blocks of this size start the same episode at a reset (one draw of
    object, pose, wrist rotation and initial hand noise per block): a search over K candidate
    controls on one scene, or paired comparisons. The draws of block b equal those of world b in a
    simulator with ``num_worlds / episode_group`` worlds, the same seed and a group of 1."""

    def __post_init__(self):
        super().__post_init__()
        if self.num_worlds < 1:
            raise ValueError(f"SimConfig.num_worlds must be >= 1, got {self.num_worlds}")
        if self.episode_group < 1 or self.num_worlds % self.episode_group:
            raise ValueError(
                f"SimConfig.episode_group must be >= 1 and divide num_worlds ({self.num_worlds}), got {self.episode_group}"
            )
        if self.contacts_per_world is None:
            self.contacts_per_world = 256 if "mesh" in self.object.types else 64


INITIAL_POSES = ("ready", "open", "zero")
"""Names of the hand poses at reset (see ``SimConfig.initial_pose``)."""

_THUMB_OUT = (1, 2)
"""Action indices of Thumb1.twist and Thumb1.z: at their upper limits the thumb is swung out of the
space in front of the palm (its tip about 1 cm dorsal of the palm plane instead of 6 cm palmar)."""


def initial_pose(spec: HandSpec, name: str) -> np.ndarray:
    """The hand pose ``name`` (one of :data:`INITIAL_POSES`) in DoF coordinates [rad], action order:
    "zero" is ForceGrip's flexed zero pose, "open" the flat OVR bind pose (projected on the DoF
    axes, approximate), "ready" the open pose with the thumb swung out."""
    from forcegrip_rl.assets import load_hand_json

    if name == "zero":
        return np.zeros(23)
    offsets = [dof["zero_pose_angle_from_ovr_bind_deg_approx"] for j in load_hand_json()["joints"] for dof in j["dofs"]]
    pose = np.clip(-np.deg2rad(offsets), spec.dof_lower, spec.dof_upper)
    if name == "ready":
        pose[list(_THUMB_OUT)] = np.asarray(spec.dof_upper)[list(_THUMB_OUT)]
    return pose


class HandSimulator:
    """N worlds of the ForceGrip hand and one object each. See the module docstring for timing and frames.

    Outputs (attributes, refreshed after :meth:`step` / :meth:`reset`; shapes with N worlds; views
    and buffers overwritten in place by the next refresh: clone to keep a value):
        joint_pos (N, 17, 3): joint origins (child-bone origins) in the wrist frame [m].
        tip_pos (N, 5, 3): fingertips (Thumb..Pinky) in the wrist frame [m].
        dof_pos, dof_vel, dof_acc (N, 23): DoF angles [rad], velocities [rad/s], accelerations over the
            last physics step [rad/s^2], action order.
        link_vel (N, 17, 3): link linear velocity (world velocity, wrist not subtracted) rotated into
            the wrist frame [m/s].
        contact_force (N, 19, 3): per-collider contact force from the object, mean over the decision's
            physics steps, wrist frame, magnitude capped at ``force_cap`` [N].
        grip_kgf (N,): total grip force = sum of the 19 force magnitudes [kgf].
        gravity_dir (N, 3): gravity acceleration in the wrist frame [m/s^2].
        wrist_pos_w, wrist_quat_w (N, 3/4): wrist pose, world frame.
        object_pos, object_quat (N, 3/4): object pose in the wrist frame; object_pos_w, object_quat_w
            in the world frame; object_spawn_pos (N, 3): its spawn position in the wrist frame.
        object_type (N,) int64, object_size (N, 3) [m]: see :mod:`forcegrip_rl.sim.objects`.
        dof_target (N, 23): current PD targets [rad]; last_delta (N, 23): the last action as a target
            change clamped to +-max_delta_deg, before the joint-limit clamp [rad] (the demo's
            previousAction, HandMLAgent.OnActionReceived); at a limit it exceeds the applied change.
        body_pos_w, body_quat_w (N, 18, 3/4): hand body poses, world frame.
        held (N,) bool: object still held kinematic.
    """

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        self.spec = load_hand_spec()
        self.device = wp.get_device(cfg.device)
        self.torch_device = torch.device("cuda", self.device.ordinal) if self.device.is_cuda else torch.device("cpu")
        if self.device.is_cuda:
            # Torch and Warp share one (non-default) stream, so their work is ordered and capturable.
            self._stream = torch.cuda.Stream(device=self.torch_device)
            torch.cuda.set_stream(self._stream)
            wp.set_stream(wp.stream_from_torch(self._stream), device=self.device)
        n = cfg.num_worlds
        self.num_worlds = n
        self.generator = torch.Generator(device=self.torch_device).manual_seed(cfg.seed)
        self._build(n)
        self._allocate(n)
        self.reset()

    # ------------------------------------------------------------------ build
    def _build(self, n: int) -> None:
        cfg = self.cfg
        world = newton.ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
        world.rigid_gap = cfg.rigid_gap
        hand = add_hand(world, self.spec, cfg.hand)
        obj_body, obj_joint, obj_shape, variants = add_object(world, cfg.object)
        builder = newton.ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
        builder.rigid_gap = cfg.rigid_gap
        builder.replicate(world, n)
        self.model = builder.finalize(device=self.device)
        m = self.model
        self.bodies_per_world = m.body_count // n
        self.coords_per_world = m.joint_coord_count // n
        self.dofs_per_world = m.joint_dof_count // n
        self.shapes_per_world = m.shape_count // n
        self._obj_body = obj_body
        q_start = world.joint_q_start
        qd_start = world.joint_qd_start
        self._wrist_coord, self._wrist_dof = q_start[hand.wrist_joint], qd_start[hand.wrist_joint]
        self._obj_coord, self._obj_dof = q_start[obj_joint], qd_start[obj_joint]
        self._finger_coord = q_start[hand.finger_joints[0]]
        self._finger_dof = qd_start[hand.finger_joints[0]]
        self._obj_shape = obj_shape
        self._capsules = hand.capsule_shapes
        self._variant_of_type = {k: i for i, k in enumerate(variants)}

        self.solver = newton.solvers.SolverMuJoCo(
            m,
            use_mujoco_contacts=False,
            nconmax=cfg.contacts_per_world,
            njmax=cfg.njmax,
            iterations=cfg.solver_iterations,
            ls_iterations=cfg.ls_iterations,
            cone=cfg.cone,
            impratio=cfg.impratio,
            jacobian=cfg.jacobian,
        )
        newton_adapter.check_solver(self.solver)
        self.pipeline = newton.CollisionPipeline(
            m, broad_phase="explicit", rigid_contact_max=cfg.contacts_per_world * n, verify_buffers=False
        )
        self.contacts = self.pipeline.contacts()
        sensing = [w * self.shapes_per_world + s for w in range(n) for s in self._capsules]
        self.sensor = SensorContact(m, sensing_shapes=sensing, request_contact_attributes=False)
        kinds = set(self.sensor.solver_observable_kinds)
        if not self.device.is_cpu:
            kinds.add(self.solver.ObservableKind.OVERFLOW)
        self.observables = self.solver.observables(kinds=kinds, contacts=self.contacts)
        opt = getattr(self.solver.mjw_model, "opt", None)
        if opt is not None and hasattr(opt, "warn_overflow"):  # counted, not printed every step
            opt.warn_overflow = int(opt.warn_overflow) & ~_QUALITY_BITS
        # The object is held by its (otherwise inactive) kinematic-root weld, switched per world by
        # the step kernel: no model notification, so holds and releases cost nothing extra.
        self._obj_weld = newton_adapter.root_weld_equality(self.solver, obj_body)
        self.state_0, self.state_1 = m.state(), m.state()
        self.control = m.control()
        newton.eval_fk(m, m.joint_q, m.joint_qd, self.state_0)

    def _allocate(self, n: int) -> None:
        cfg, spec, dev = self.cfg, self.spec, self.torch_device
        S, B, C, D = cfg.substeps, self.bodies_per_world, self.coords_per_world, self.dofs_per_world
        wd = self.device
        self._wrist_pos = wp.zeros((n, S), dtype=wp.vec3, device=wd)
        self._wrist_rot = wp.zeros((n, S), dtype=wp.quat, device=wd)
        self._wrist_v = wp.zeros((n, S), dtype=wp.vec3, device=wd)
        self._wrist_w = wp.zeros((n, S), dtype=wp.vec3, device=wd)
        self.wrist_traj = {
            "pos": wp.to_torch(self._wrist_pos),
            "quat": wp.to_torch(self._wrist_rot),
            "lin_vel": wp.to_torch(self._wrist_v),
            "ang_vel": wp.to_torch(self._wrist_w),
        }
        """Per-world wrist pose/velocity for each physics step of the next decision (world frame):
        pos (N, S, 3) [m], quat (N, S, 4) xyzw, lin_vel (N, S, 3) [m/s], ang_vel (N, S, 3) [rad/s]."""
        self._hold_left = wp.zeros(n, dtype=wp.int32, device=wd)
        self._hold_pose = wp.zeros(n, dtype=wp.transform, device=wd)
        self._force_sum = wp.zeros((n, len(self._capsules)), dtype=wp.vec3, device=wd)
        self._views = {}
        for st in (self.state_0, self.state_1):
            self._views[id(st)] = (
                st.joint_q.reshape((n, C)),
                st.joint_qd.reshape((n, D)),
                st.body_q.reshape((n, B)),
                st.body_qd.reshape((n, B)),
                st.body_f.reshape((n, B)),
            )
        self._torch_views = {key: tuple(wp.to_torch(a) for a in views[:4]) for key, views in self._views.items()}
        # torch views of Newton's arrays
        self._t_target = wp.to_torch(self.control.joint_target_q).view(n, C)[
            :, self._finger_coord : self._finger_coord + 23
        ]
        self._t_target_qd = wp.to_torch(self.control.joint_target_qd).view(n, D)[
            :, self._finger_dof : self._finger_dof + 23
        ]
        self._t_hold_left = wp.to_torch(self._hold_left)
        self._t_force_sum = wp.to_torch(self._force_sum)
        self._target_q = self.control.joint_target_q.reshape((n, C))
        self._target_qd = self.control.joint_target_qd.reshape((n, D))
        self._variant = wp.zeros(n, dtype=wp.int32, device=wd)
        self._variant_bodies = wp.array(np.arange(n, dtype=np.int32) * B + self._obj_body, dtype=wp.int32, device=wd)
        self._art_mask = wp.zeros(self.model.articulation_count, dtype=wp.bool, device=wd)
        if self.observables.overflow is not None:
            self._t_overflow = wp.to_torch(self.observables.overflow)
            self._overflow_acc = torch.zeros(n, dtype=torch.int32, device=dev)
        else:
            self._t_overflow = None
        self._contact_counter = wp.to_torch(self.contacts.rigid_contact_count)
        self._max_contacts_seen = torch.zeros((), dtype=torch.int32, device=dev)
        self._t_niter = wp.to_torch(self.solver.mjw_data.solver_niter)
        self._niter_acc = torch.zeros(2, dtype=torch.float32, device=dev)
        """Sums over decisions of the mean and of the max over worlds of the solver's iterations."""
        self._niter_decisions = 0
        self.overflow_count = 0
        """Worlds (summed over checks) that overflowed a contact/constraint buffer."""
        self.diverged = torch.zeros(n, dtype=torch.bool, device=dev)
        """(N,) worlds whose physics state is non-finite after the last decision."""
        self._diverged_acc = torch.zeros(n, dtype=torch.bool, device=dev)
        self._unclear_acc = torch.zeros(n, dtype=torch.int32, device=dev)
        self._wp_unclear = wp.from_torch(self._unclear_acc)
        self.unclear_spawn_count = 0
        """Episodes since construction whose object found no spawn clearance (see ``check_overflow``)."""
        self.diverged_count = 0
        """Worlds (summed over checks) whose state became non-finite."""
        self.iteration_limit_count = 0
        """Worlds (summed over checks) whose solver hit its iteration or line-search limit (GPU only)."""

        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)
        self.dof_lower, self.dof_upper = f(spec.dof_lower), f(spec.dof_upper)
        self._init_pose = f(initial_pose(spec, cfg.initial_pose))
        self._wp_tip_body = wp.array(np.asarray(spec.tip_body, dtype=np.int32), dtype=wp.int32, device=self.device)
        self._wp_tip_offset = wp.array(np.asarray(spec.tip_offset, dtype=np.float32), dtype=wp.vec3, device=self.device)
        self.max_delta = math.radians(cfg.max_delta_deg)
        self.object_type = torch.zeros(n, dtype=torch.long, device=dev)
        self.object_size = torch.zeros(n, 3, device=dev)
        self.object_spawn_pos = torch.zeros(n, 3, device=dev)
        self.last_delta = torch.zeros(n, 23, device=dev)
        self.dof_acc = torch.zeros(n, 23, device=dev)
        # wrist-frame outputs, written by the hand_frame_outputs kernel (torch buffers, Warp views)
        L, T, C = B - 2, len(spec.tip_offset), len(self._capsules)
        self.joint_pos = torch.zeros(n, L, 3, device=dev)
        self.tip_pos = torch.zeros(n, T, 3, device=dev)
        self.link_vel = torch.zeros(n, L, 3, device=dev)
        self.contact_force = torch.zeros(n, C, 3, device=dev)
        self.object_pos = torch.zeros(n, 3, device=dev)
        self.object_quat = torch.zeros(n, 4, device=dev)
        self.gravity_dir = torch.zeros(n, 3, device=dev)
        self.grip_kgf = torch.zeros(n, device=dev)
        v3 = lambda t: wp.from_torch(t, dtype=wp.vec3)
        self._output_arrays = [
            v3(self.joint_pos),
            v3(self.tip_pos),
            v3(self.link_vel),
            v3(self.contact_force),
            v3(self.object_pos),
            wp.from_torch(self.object_quat, dtype=wp.quat),
            v3(self.gravity_dir),
            wp.from_torch(self.grip_kgf),
        ]
        self._decision_count = 0
        self._constants_ready = False
        mjm = self.solver.mjw_model
        self._obj_mass = wp.zeros(n, dtype=wp.float32, device=wd)
        self._obj_inertia = wp.zeros(n, dtype=wp.vec3, device=wd)
        self._t_obj_mass, self._t_obj_inertia = wp.to_torch(self._obj_mass), wp.to_torch(self._obj_inertia)
        self._mj_obj_body = int(np.flatnonzero(self.solver.mjc_body_to_newton.numpy()[0] == self._obj_body)[0])
        self._mj_obj_dof = int(mjm.body_dofadr.numpy()[self._mj_obj_body])
        self._graphs = {}  # id of the state buffer a decision starts from -> the CUDA graph of its steps
        self._use_graphs = self.cfg.cuda_graph
        self._t_mj_body_mass = wp.to_torch(mjm.body_mass)
        self._t_mj_body_inertia = wp.to_torch(mjm.body_inertia)
        self._drive = self._drive_constants()
        self._allocate_episode_start(n)

    def _drive_constants(self) -> tuple[kernels.WristTrack, kernels.ObjectHold, kernels.MujocoObjectArrays]:
        """The step kernel's wrist trajectory, object hold and MuJoCo arrays (built once: every
        array in them is allocated once and written in place)."""
        cfg, mjm = self.cfg, self.solver.mjw_model
        wrist = kernels.WristTrack()
        wrist.pos, wrist.rot, wrist.lin_vel, wrist.ang_vel = (
            self._wrist_pos,
            self._wrist_rot,
            self._wrist_v,
            self._wrist_w,
        )
        wrist.coord, wrist.dof = self._wrist_coord, self._wrist_dof
        obj = kernels.ObjectHold()
        obj.hold_left, obj.hold_pose = self._hold_left, self._hold_pose
        obj.coord, obj.dof, obj.body, obj.weld = self._obj_coord, self._obj_dof, self._obj_body, self._obj_weld
        obj.mj_body, obj.mj_dof = self._mj_obj_body, self._mj_obj_dof
        obj.hold_mass_scale, obj.contact_mass = cfg.hold_mass_scale, cfg.contact_mass or 0.0
        obj.mass, obj.inertia = self._obj_mass, self._obj_inertia
        mj = kernels.MujocoObjectArrays()
        mj.eq_active = self.solver.mjw_data.eq_active
        mj.body_mass, mj.body_inertia = mjm.body_mass, mjm.body_inertia
        mj.body_invweight, mj.dof_invweight = mjm.body_invweight0, mjm.dof_invweight0
        return wrist, obj, mj

    def _allocate_episode_start(self, n: int) -> None:
        """Constants and buffers of :meth:`reset` (random draws, world mask, kernel views)."""
        cfg, dev, wd = self.cfg, self.torch_device, self.device
        c = kernels.EpisodeStart()
        c.objects = object_sampling(cfg.object, wd)
        c.variant_of_type = wp.array(
            [self._variant_of_type.get(k, -1) for k in OBJECT_TYPES], dtype=wp.int32, device=wd
        )
        c.init_pose = wp.from_torch(self._init_pose)
        c.dof_lower, c.dof_upper = wp.from_torch(self.dof_lower), wp.from_torch(self.dof_upper)
        c.noise = math.radians(cfg.initial_noise_deg)
        c.random_wrist_rotation = int(cfg.random_wrist_rotation)
        c.wrist_rotation = wp.quat(*cfg.wrist_rotation)
        c.hold_steps = int(round(cfg.hold_time / cfg.physics_dt))
        c.wrist_coord, c.object_coord = self._wrist_coord, self._obj_coord
        c.finger_coord, c.finger_dof = self._finger_coord, self._finger_dof
        c.articulations = self.model.articulation_count // n
        self._episode = c
        self._t_reset_mask = torch.zeros(n, dtype=torch.bool, device=dev)
        self._t_pick = torch.zeros(n, dtype=torch.int32, device=dev)
        self._t_uniform = torch.zeros(n, 29, device=dev)
        self._t_normal = torch.zeros(n, 8, device=dev)
        self._reset_mask = wp.from_torch(self._t_reset_mask, dtype=wp.bool)
        self._pick, self._uniform, self._normal = (
            wp.from_torch(t) for t in (self._t_pick, self._t_uniform, self._t_normal)
        )
        self._wp_object_type = wp.from_torch(self.object_type, dtype=wp.int64)
        self._wp_object_size = wp.from_torch(self.object_size, dtype=wp.vec3)
        self._wp_spawn_pos = wp.from_torch(self.object_spawn_pos, dtype=wp.vec3)
        data = self.solver.mjw_data
        self._episode_outputs = [  # after the current state's joint_q, joint_qd views
            self._target_q,
            self._target_qd,
            self._hold_pose,
            self._hold_left,
            self._variant,
            self._wp_object_type,
            self._wp_object_size,
            self._wp_spawn_pos,
            self._wrist_pos,
            self._wrist_rot,
            self._wrist_v,
            self._wrist_w,
            data.qacc_warmstart,
            data.qacc,
            data.cvel,
            self._force_sum,
            self._art_mask,
            wp.from_torch(self.diverged, dtype=wp.bool),
            wp.from_torch(self.last_delta),
            wp.from_torch(self.dof_acc),
        ]
        self._clearance = self._hand_clearance()
        mesh = cfg.object.mesh
        inertia = np.zeros(3)
        if mesh is not None:
            inertia = np.diag(np.asarray(mesh.moment_inertia)) / max(float(mesh.mass), 1e-12) * cfg.object.mass
        m = self.model
        shapes = kernels.ObjectShapes()
        shapes.shapes_per_world, shapes.object_shape = self.shapes_per_world, self._obj_shape
        shapes.bodies_per_world, shapes.object_body = self.bodies_per_world, self._obj_body
        shapes.mass, shapes.mesh_inertia = cfg.object.mass, wp.vec3(*[float(x) for x in inertia])
        shapes.shape_scale, shapes.shape_radius = m.shape_scale, m.shape_collision_radius
        shapes.aabb_lower, shapes.aabb_upper = m.shape_collision_aabb_lower, m.shape_collision_aabb_upper
        shapes.body_mass, shapes.body_inv_mass, shapes.body_com = m.body_mass, m.body_inv_mass, m.body_com
        shapes.body_inertia, shapes.body_inv_inertia = m.body_inertia, m.body_inv_inertia
        self._object_shape_args = [shapes, self._reset_mask, self._wp_object_type, self._wp_object_size]

    def _hand_clearance(self) -> kernels.HandClearance:
        """Constants of the spawn-clearance kernel: the capsules of world 0 (body, pose, radius, half
        height), the margin and the search, and the mesh object's Warp mesh (id 0 without one)."""
        m, wd = self.model, self.device
        caps = list(self._capsules)
        c = kernels.HandClearance()
        c.body = wp.array(m.shape_body.numpy()[caps].astype(np.int32), dtype=wp.int32, device=wd)
        c.xform = wp.array(m.shape_transform.numpy()[caps], dtype=wp.transform, device=wd)
        scale = m.shape_scale.numpy()[caps]
        c.radius = wp.array(scale[:, 0].astype(np.float32), dtype=float, device=wd)
        c.half_height = wp.array(scale[:, 1].astype(np.float32), dtype=float, device=wd)
        c.margin = self.cfg.spawn_clearance or 0.0
        c.step = 0.001
        c.max_steps = 200
        mesh = self.cfg.object.mesh
        if mesh is not None:
            self._clearance_mesh = warp_mesh(mesh, wd)
            c.mesh = self._clearance_mesh.id
        return c

    # ------------------------------------------------------------------ views
    @property
    def capsule_shape_rows(self) -> tuple[int, ...]:
        """Shape index of each hand collider within a world, in the sensors' collider order (world
        w's is ``w * shapes_per_world + row``)."""
        return tuple(self._capsules)

    @property
    def object_shape_row(self) -> int:
        """Shape index of the object's collider within a world (world w's is
        ``w * shapes_per_world + object_shape_row``)."""
        return self._obj_shape

    @property
    def body_q_array(self) -> wp.array:
        """The current body poses as a Warp (N, bodies) ``transform`` array (world frame, no copy)."""
        return self._views[id(self.state_0)][2]

    def _torch_state(self, st):
        """(joint_q (N, coords), joint_qd (N, dofs), body_q (N, B, 7), body_qd (N, B, 6)) torch views
        of state ``st`` (made once per state)."""
        return self._torch_views[id(st)]

    # ------------------------------------------------------------------ reset
    @torch.no_grad()
    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Start new episodes in the worlds where ``mask`` (N,) bool is True (all if None): new
        random object (type, size, rotation, offset), wrist rotation and initial hand pose, object
        held for ``hold_time``. Other worlds are left bit-identical. Random draws are made for all
        worlds and applied only to the masked ones, so the stream of draws does not depend on mask.
        No host synchronization: three random draws, two kernels of ours, Newton's variant selection
        and notification, and forward kinematics of the masked worlds."""
        n = self.num_worlds
        if mask is None:
            self._t_reset_mask.fill_(True)
        else:
            if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or mask.numel() != n:
                got = f"{mask.dtype} {tuple(mask.shape)}" if isinstance(mask, torch.Tensor) else type(mask).__name__
                raise ValueError(f"reset mask must be a bool tensor with {n} entries (one per world), got {got}")
            self._t_reset_mask.copy_(mask.reshape(n))
        g, k = self.generator, self.cfg.episode_group
        if k == 1:
            self._t_pick.random_(0, len(self.cfg.object.types), generator=g)
            self._t_uniform.uniform_(generator=g)
            self._t_normal.normal_(generator=g)
        else:  # one draw per block of worlds, repeated over the block
            b, dev = n // k, self.torch_device
            pick = torch.randint(0, len(self.cfg.object.types), (b,), generator=g, device=dev, dtype=torch.int32)
            uniform = torch.rand(b, self._t_uniform.shape[1], generator=g, device=dev)
            normal = torch.randn(b, self._t_normal.shape[1], generator=g, device=dev)
            self._t_pick.copy_(pick.repeat_interleave(k))
            self._t_uniform.copy_(uniform.repeat_interleave(k, 0))
            self._t_normal.copy_(normal.repeat_interleave(k, 0))
        jq, jqd, _, _, _ = self._views[id(self.state_0)]
        wp.launch(
            kernels.start_episodes,
            dim=n,
            inputs=[self._episode, self._reset_mask, self._pick, self._uniform, self._normal],
            outputs=[jq, jqd, *self._episode_outputs],
            device=self.device,
        )
        flags = self.model.select_body_variants(self._variant, bodies=self._variant_bodies)
        wp.launch(kernels.write_object_shapes, dim=n, inputs=self._object_shape_args, device=self.device)
        inertial = int(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)
        if self._constants_ready:
            # Fast path: the object's mass properties go to MuJoCo directly and its inverse weights are
            # set by the step kernel, instead of Newton's full qpos0 constant recomputation
            # (set_const: hundreds of kernel launches per reset).
            self.solver.notify_model_changed((flags & ~inertial) | int(newton.ModelFlags.SHAPE_PROPERTIES))
        else:
            self.solver.notify_model_changed(flags | int(newton.ModelFlags.SHAPE_PROPERTIES) | inertial)
            self._constants_ready = True
        self._write_object_mujoco_inertia()
        # forward kinematics of the reset worlds only
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self._art_mask)
        jq, _, bq, _, _ = self._views[id(self.state_0)]
        if self.cfg.spawn_clearance is not None:
            wp.launch(
                kernels.clear_hand,
                dim=n,
                inputs=[
                    self._clearance,
                    self._reset_mask,
                    self._wp_object_type,
                    self._wp_object_size,
                    self._wrist_coord,
                    self._obj_coord,
                    self._obj_body,
                ],
                outputs=[jq, bq, self._hold_pose, self._wp_spawn_pos, self._wp_unclear],
                device=self.device,
            )
        self._refresh_outputs()

    def _write_object_mujoco_inertia(self) -> None:
        """Push the objects' mass properties into MuJoCo (cheap: two kernels) and keep them as the
        per-world base values the step kernel scales while an object is held."""
        newton_adapter.push_inertial_properties(self.solver)
        self._t_obj_mass.copy_(self._t_mj_body_mass[:, self._mj_obj_body])
        self._t_obj_inertia.copy_(self._t_mj_body_inertia[:, self._mj_obj_body])

    def _hold_wrist(self) -> None:
        """Fill every world's wrist trajectory with its current wrist pose and zero velocity (hold still)."""
        jq = self._torch_state(self.state_0)[0]
        wc, traj = self._wrist_coord, self.wrist_traj
        traj["pos"].copy_(jq[:, None, wc : wc + 3])
        traj["quat"].copy_(jq[:, None, wc + 3 : wc + 7])
        traj["lin_vel"].zero_()
        traj["ang_vel"].zero_()

    # ------------------------------------------------------------------ step
    @torch.no_grad()
    def step(self, action: torch.Tensor) -> None:
        """Advance one decision. ``action`` (N, 23) in [-1, 1] (values outside are clipped): the change
        of each DoF's PD target as a fraction of ``max_delta_deg``. Uses :attr:`wrist_traj`, then
        resets it to hold the new wrist pose."""
        n = self.num_worlds
        action = torch.as_tensor(action, device=self.torch_device, dtype=torch.float32)
        if action.shape != (n, 23):
            raise ValueError(f"action must have shape ({n}, 23), got {tuple(action.shape)}")
        if self.cfg.check_actions and not bool(torch.isfinite(action).all()):
            bad = (~torch.isfinite(action)).any(dim=1).nonzero().flatten().tolist()
            raise ValueError(f"non-finite action (NaN/inf) in worlds {bad[:10]}")
        # the demo's previousAction: the action clamped to +-max_delta, not to the joint limits
        torch.mul(action.clamp(-1.0, 1.0), self.max_delta, out=self.last_delta)
        target = torch.clamp(self._t_target + self.last_delta, self.dof_lower, self.dof_upper)
        if self.cfg.target_velocity:
            self._t_target_qd.copy_((target - self._t_target) / self.cfg.decision_dt)
        self._t_target.copy_(target)
        self._t_force_sum.zero_()

        # A graph replays the buffers it was captured with, while the steps swap state_0 and state_1:
        # an odd number of substeps ends a decision in the other buffer, so each start buffer gets
        # its own graph (one for an even number, two alternating for an odd one). The swaps are Python's:
        # a capture makes them (it runs _physics_steps), a replay does not, so after a replay the
        # references are swapped here as the steps would have (an odd count: once).
        start = id(self.state_0)
        graph = self._graphs.get(start)
        replay = graph is not None
        if graph is None and self.device.is_cuda and self._use_graphs:
            states = self.state_0, self.state_1
            try:
                with wp.ScopedCapture(device=self.device) as cap:
                    self._physics_steps()  # records the launches (and the swaps) without running them
                graph = self._graphs[start] = cap.graph
            except Exception as e:  # a step path that cannot be captured still runs, slower
                warnings.warn(
                    f"CUDA graph capture failed ({e!r}); stepping without a graph", RuntimeWarning, stacklevel=2
                )
                self._use_graphs = False  # this simulator's; the (maybe shared) config is left as it is
                self.state_0, self.state_1 = states  # the steps below run from where the decision starts
        if graph is not None:
            wp.capture_launch(graph)
            if replay and self.cfg.substeps % 2:
                self.state_0, self.state_1 = self.state_1, self.state_0
        else:
            self._physics_steps()
        self._after_step()

    def _physics_steps(self) -> None:
        cfg = self.cfg
        for s in range(cfg.substeps):
            jq, jqd, bq, bqd, bf = self._views[id(self.state_0)]
            wp.launch(
                kernels.drive_roots,
                dim=self.num_worlds,
                inputs=[s, *self._drive, jq, jqd, bq, bqd, bf, wp.vec3(0.0, 0.0, -GRAVITY)],
                device=self.device,
            )
            self.pipeline.collide(self.state_0, self.contacts)
            self.solver.step(
                self.state_0, self.state_1, self.control, self.contacts, cfg.physics_dt, observables=self.observables
            )
            self.sensor.update(self.state_1, self.contacts, observables=self.observables)
            wp.launch(
                kernels.accumulate_forces,
                dim=self.num_worlds * len(self._capsules),
                inputs=[self.sensor.total_force, len(self._capsules), self._force_sum],
                device=self.device,
            )
            self.state_0, self.state_1 = self.state_1, self.state_0

    def _after_step(self) -> None:
        cfg = self.cfg
        _, qd_now, _, _ = self._torch_state(self.state_0)
        _, qd_prev, _, _ = self._torch_state(self.state_1)
        fd = self._finger_dof
        torch.sub(qd_now[:, fd : fd + 23], qd_prev[:, fd : fd + 23], out=self.dof_acc).div_(cfg.physics_dt)
        self._decision_count += 1
        if self._t_overflow is not None:
            self._overflow_acc |= self._t_overflow
        self._max_contacts_seen = torch.maximum(self._max_contacts_seen, self._contact_counter[0])
        it = self._t_niter.float()
        self._niter_acc[0] += it.mean()
        self._niter_acc[1] += it.max()
        self._niter_decisions += 1
        jq_now = self._torch_state(self.state_0)[0]
        torch.logical_not(torch.isfinite(jq_now).all(dim=1), out=self.diverged)
        self._diverged_acc |= self.diverged
        if self._decision_count % cfg.overflow_check_every == 0:
            self.check_overflow()
        self._hold_wrist()
        self._refresh_outputs()

    def check_overflow(self) -> int:
        """Read the accumulated overflow flags (host sync); raise or warn per ``on_overflow``; warn
        about worlds that became non-finite and new objects that found no spawn clearance. Returns
        the number of worlds that overflowed since the last check."""
        worlds = 0
        if self._t_overflow is not None:
            capacity = self._overflow_acc & ~_QUALITY_BITS
            worlds = int((capacity != 0).sum())
            self.iteration_limit_count += int(((self._overflow_acc & _QUALITY_BITS) != 0).sum())
            bits = int(capacity.max())
            self._overflow_acc.zero_()
        else:  # CPU backend: compare the live contact count with the pipeline's capacity
            peak = int(self._max_contacts_seen)
            worlds = int(peak >= self.contacts.rigid_contact_max)
            bits = peak
        diverged = int(self._diverged_acc.sum())
        self._diverged_acc.zero_()
        unclear = int(self._unclear_acc.sum())
        self._unclear_acc.zero_()
        if unclear:
            self.unclear_spawn_count += unclear
            warnings.warn(
                f"{unclear} new object(s) found no spawn clearance of {self.cfg.spawn_clearance} m within "
                f"{self._clearance.max_steps * self._clearance.step:.2f} m of their drawn position and start where "
                "the search ended, likely out of reach; lower SimConfig.spawn_clearance or move "
                "ObjectConfig.base_position",
                RuntimeWarning,
                stacklevel=2,
            )
        if diverged:
            self.diverged_count += diverged
            warnings.warn(
                f"the physics state of {diverged} world(s) became non-finite (NaN/inf); they are flagged in "
                "HandSimulator.diverged (the env terminates them) and recover at their next reset",
                RuntimeWarning,
                stacklevel=2,
            )
        if worlds:
            self.overflow_count += worlds
            msg = (
                f"contact/constraint buffer overflow in {worlds} world(s) (flags {bits:#x}); contacts were "
                f"dropped. Increase SimConfig.contacts_per_world (now {self.cfg.contacts_per_world}) or njmax."
            )
            if self.cfg.on_overflow == "raise":
                raise ContactOverflowError(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return worlds

    def pop_solver_stats(self) -> dict[str, float]:
        """MuJoCo's solver iterations in the last physics step of each decision since the previous
        call, averaged over those decisions (NaN if none), then reset (host sync): the mean over
        worlds and the max over worlds. On a GPU every world's step costs the max: MuJoCo Warp
        iterates while any world is still solving (``SimConfig.solver_iterations`` caps it)."""
        d = self._niter_decisions
        mean, step_max = (self._niter_acc / d).tolist() if d else (float("nan"), float("nan"))
        self._niter_acc.zero_()
        self._niter_decisions = 0
        return {"solver_iters_mean": mean, "solver_iters_step_max": step_max}

    @property
    def max_contacts_seen(self) -> int:
        """Largest total rigid contact count seen in a physics step so far (host sync)."""
        return int(self._max_contacts_seen)

    # ------------------------------------------------------------------ outputs
    def _refresh_outputs(self) -> None:
        """Recompute the outputs from the current state (wrist-frame ones: one kernel, in place)."""
        cfg = self.cfg
        jq, jqd, bq, _ = self._torch_state(self.state_0)
        B = self.bodies_per_world
        hand_q = bq[:, : B - 1]
        self.wrist_pos_w, self.wrist_quat_w = hand_q[:, 0, :3], hand_q[:, 0, 3:]
        self.body_pos_w, self.body_quat_w = hand_q[..., :3], hand_q[..., 3:]
        ob = bq[:, self._obj_body]
        self.object_pos_w, self.object_quat_w = ob[:, :3], ob[:, 3:]
        fc, fd = self._finger_coord, self._finger_dof
        self.dof_pos = jq[:, fc : fc + 23]
        self.dof_vel = jqd[:, fd : fd + 23]
        self.dof_target = self._t_target
        _, _, body_q, body_qd, _ = self._views[id(self.state_0)]
        wp.launch(
            kernels.hand_frame_outputs,
            dim=self.num_worlds,
            inputs=[
                body_q,
                body_qd,
                self._force_sum,
                self._wp_tip_body,
                self._wp_tip_offset,
                self._obj_body,
                wp.vec3(0.0, 0.0, -GRAVITY),
                1.0 / cfg.substeps,
                cfg.force_cap,
                GRAVITY,
            ],
            outputs=self._output_arrays,
            device=self.device,
        )
        self.held = self._t_hold_left > 0
