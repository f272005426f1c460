"""`ForceGripEnv`: the batched hand simulator as a TorchRL ``EnvBase`` (batch_size [N]).

The base env is the physics plus the observations that come straight out of it; the trigger, the
wrist motion, the geometry sensors, the rewards, the episode limit and the grouping of observations
are transforms (see :func:`forcegrip_rl.envs.make_env`).

Keys written by the base env (wrist frame, SI units, float32):
    ("obs", "hand") (N, 186): joint+tip positions (66) [m], DoF angles (23) [rad], link linear
        velocities (51) [m/s], DoF velocities (23) [rad/s], DoF accelerations * physics_dt (23) [rad/s].
    "gravity" (N, 3): gravity in the wrist frame [m/s^2].
    "contact_force" (N, 57): per-collider decision-mean contact force (19 x 3) [N], capped at 98.1 N.
    "grip_kgf" (N, 1): total grip force (sum of the 19 magnitudes) [kgf].
    "prev_action" (N, 23): the last action as a target change clamped to +-max_delta_deg (not to
        the joint limits) [rad], as the demo's previousAction.
    "object_drift" (N, 1): distance of the object from its spawn position, wrist frame [m].
    "held" (N, 1) bool: the object is still held kinematic.
    ("sim", "body_q") (N, B, 7): every body's pose, world frame [m, xyzw] (what the geometry
        sensors and the wrist motion read); ("sim", "object_type") (N,) int32 (sensors' type ids),
        ("sim", "object_size") (N, 3) [m], ("sim", "object_pose") (N, 7) world frame.
    "reward" (N, 1): 0 here; reward transforms add their terms.
    "terminated": object_drift > termination_distance (never while held), or a world whose physics
        state became non-finite (its observations read 0; its reset restores it).
Action: "action" (N, 23) in [-1, 1], the change of each DoF target as a fraction of max_delta_deg.
Optional input ("wrist_traj", "pos"|"quat"|"lin_vel"|"ang_vel") (N, S, 3|4|3|3): the wrist's pose and
velocity for each physics step of the decision, world frame (written by the wrist-motion transform;
without it the wrist holds still).
"""

from __future__ import annotations

import hashlib

import torch
import warp as wp
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from forcegrip_rl.layout import ACTION_SIZE, HAND_SIZE, PART_SIZES
from forcegrip_rl.sim import HandSimulator, SimConfig
from forcegrip_rl.sim.objects import warp_mesh

__all__ = ["ForceGripEnv"]


class ForceGripEnv(EnvBase):
    """Physics of N ForceGrip worlds as a TorchRL env.

    Args:
        sim_cfg: simulator settings (its ``num_worlds`` and ``device`` define batch size and device).
        termination_distance: early termination when the object drifts farther than this from its
            spawn position in the wrist frame [m] (ForceGrip: 0.1).
    """

    batch_locked = True

    def __init__(self, sim_cfg: SimConfig, termination_distance: float = 0.1):
        if termination_distance <= 0.0:
            raise ValueError(f"termination_distance must be > 0, got {termination_distance}")
        self.sim = HandSimulator(sim_cfg)
        super().__init__(batch_size=torch.Size([sim_cfg.num_worlds]), device=self.sim.torch_device)
        self.termination_distance = float(termination_distance)
        self.generator = self.sim.generator
        """The one random generator of the env and its transforms (its state is the env's RNG state)."""
        n = sim_cfg.num_worlds
        f = lambda *s: Unbounded(shape=(n, *s), dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(
            obs=Composite(hand=f(HAND_SIZE), shape=(n,), device=self.device),
            gravity=f(PART_SIZES["gravity"]),
            contact_force=f(PART_SIZES["contact_force"]),
            grip_kgf=f(1),
            prev_action=f(PART_SIZES["prev_action"]),
            object_drift=f(1),
            held=Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device),
            sim=Composite(
                body_q=f(self.sim.bodies_per_world, 7),
                object_type=Unbounded(shape=(n,), dtype=torch.int32, device=self.device),
                object_size=f(3),
                object_pose=f(7),
                shape=(n,),
                device=self.device,
            ),
            shape=(n,),
            device=self.device,
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, ACTION_SIZE), dtype=torch.float32, device=self.device)
        self.reward_spec = f(1)
        bool_spec = lambda: Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=bool_spec(), terminated=bool_spec(), shape=(n,), device=self.device)
        self._mesh = None
        mesh = sim_cfg.object.mesh
        if mesh is not None:
            self._mesh = warp_mesh(mesh, self.sim.device)

    @property
    def mesh_id(self) -> int:
        """``wp.Mesh.id`` of the mesh object shared by the mesh worlds (0 without one), for the
        geometry sensors; the env keeps the mesh alive."""
        return self._mesh.id if self._mesh is not None else 0

    # -------------------------------------------------------------- helpers
    def _observe(self) -> TensorDict:
        s = self.sim
        n = s.num_worlds
        hand = torch.cat(
            [
                torch.cat([s.joint_pos, s.tip_pos], 1).reshape(n, 66),
                s.dof_pos,
                s.link_vel.reshape(n, 51),
                s.dof_vel,
                s.dof_acc * s.cfg.physics_dt,
            ],
            dim=1,
        )
        drift = (s.object_pos - s.object_spawn_pos).norm(dim=-1, keepdim=True)
        held = s.held[:, None]
        # a diverged (non-finite) world also ends its episode; its reset restores a finite state
        terminated = ((drift > self.termination_distance) & ~held) | s.diverged[:, None]
        return TensorDict(
            {
                ("obs", "hand"): torch.nan_to_num(hand, nan=0.0, posinf=0.0, neginf=0.0),
                "gravity": torch.nan_to_num(s.gravity_dir, nan=0.0),
                "contact_force": torch.nan_to_num(s.contact_force.reshape(n, 57), nan=0.0),
                "grip_kgf": torch.nan_to_num(s.grip_kgf[:, None], nan=0.0),
                "prev_action": s.last_delta.clone(),
                "object_drift": torch.nan_to_num(drift, nan=0.0),
                "held": held,
                ("sim", "body_q"): wp.to_torch(s.body_q_array).clone(),
                ("sim", "object_type"): s.object_type.to(torch.int32, copy=True),
                ("sim", "object_size"): s.object_size.clone(),
                ("sim", "object_pose"): torch.cat([s.object_pos_w, s.object_quat_w], dim=-1),
                "terminated": terminated,
                "done": terminated.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # -------------------------------------------------------------- EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.batch_size)
        self.sim.reset(mask)
        out = self._observe()
        out["terminated"].zero_()
        out["done"].zero_()
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        traj = tensordict.get("wrist_traj", None)
        if traj is not None:  # the decision's wrist trajectory, handed to the simulator
            for key, value in self.sim.wrist_traj.items():
                value.copy_(traj.get(key))
        self.sim.step(tensordict.get("action"))
        out = self._observe()
        out.set("reward", torch.zeros(*self.batch_size, 1, device=self.device))
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.generator.manual_seed(int(seed))

    def get_rng_state(self) -> torch.Tensor:
        """State of the env's random generator (simulator and every transform draw from it)."""
        return self.generator.get_state()

    def set_rng_state(self, state: torch.Tensor) -> bool:
        """Restore ``state``; True when exact. A state saved by a generator of another device type (a
        CUDA run resumed on a CPU, or the reverse) cannot be restored: the generator is then seeded from
        a hash of the saved state (deterministic, not the same stream) and this returns False."""
        state = state.cpu()
        if state.numel() == self.generator.get_state().numel():
            self.generator.set_state(state)
            return True
        digest = hashlib.sha256(state.numpy().tobytes()).digest()
        self.generator.manual_seed(int.from_bytes(digest[:8], "little") & (2**63 - 1))
        return False
