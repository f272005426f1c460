"""Forward kinematics of the ForceGrip hand in torch, from ``meta_hand.json`` alone (wrist frame, SI).

Body poses, capsule end points and fingertips for batched DoF angles (action order), differentiable
(the pinch controller's inverse kinematics runs Adam through it). Each D6 joint's DoFs rotate in
sequence about their joint-frame axes, as the simulator builds them; tested against the simulator's
fingertips.
"""

from __future__ import annotations

import numpy as np
import torch

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.sim.rotations import quat_apply, quat_conj, quat_mul

__all__ = ["HandKinematics"]


def _axis_quat(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """xyzw quaternions (..., 4) of rotations by ``angle`` (...) [rad] about the unit ``axis`` (3,)."""
    h = angle[..., None] / 2
    return torch.cat([axis * torch.sin(h), torch.cos(h)], -1)


class HandKinematics:
    """Batched forward kinematics of the hand (the wrist is the origin and identity frame).

    Attributes (float32 tensors on ``device``): ``capsule_body`` (19,) the body of each collider,
    ``capsule_start`` / ``capsule_end`` (19, 3) its segment in that body's frame [m], ``capsule_radius``
    (19,) [m], ``dof_lower`` / ``dof_upper`` (23,) the joint limits [rad].
    """

    def __init__(self, device: torch.device | str = "cpu"):
        s = load_hand_spec()
        self.device = torch.device(device)
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=self.device)
        self._ppos, self._fpar, self._fch = f(s.joint_parent_pos), f(s.joint_frame_parent), f(s.joint_frame_child)
        self._parent = [int(p) for p in s.joint_parent_body]
        self._axes = s.joint_dof_axes
        self._eye = torch.eye(3, device=self.device)
        self._tip_body = [int(b) for b in s.tip_body]
        self._tip_off = f(s.tip_offset)
        self._dof_start = np.cumsum([0] + [len(a) for a in self._axes])[:-1].tolist()
        self.capsule_body = torch.as_tensor(np.asarray(s.capsule_body), dtype=torch.long, device=self.device)
        self.capsule_start, self.capsule_end = f(s.capsule_start), f(s.capsule_end)
        self.capsule_radius = f(s.capsule_radius)
        self.dof_lower, self.dof_upper = f(s.dof_lower), f(s.dof_upper)

    def bodies(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """DoF angles ``q`` (..., 23) [rad] -> body positions (..., 18, 3) [m] and xyzw quaternions
        (..., 18, 4), wrist frame (body 0 is the wrist)."""
        sh = q.shape[:-1]
        pos = [torch.zeros(*sh, 3, device=q.device)]
        rot = [torch.tensor([0.0, 0.0, 0.0, 1.0], device=q.device).expand(*sh, 4)]
        for j, axes in enumerate(self._axes):
            pp, pq = pos[self._parent[j]], rot[self._parent[j]]
            p = pp + quat_apply(pq, self._ppos[j].expand(*sh, 3))
            r = quat_mul(pq, self._fpar[j].expand(*sh, 4))
            for i, a in enumerate(axes):
                r = quat_mul(r, _axis_quat(self._eye[a], q[..., self._dof_start[j] + i]))
            pos.append(p)
            rot.append(quat_mul(r, quat_conj(self._fch[j]).expand(*sh, 4)))
        return torch.stack(pos, -2), torch.stack(rot, -2)

    def capsule_points(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Points at fractions ``u`` (K,) along every collider's segment (start 0, end 1): (..., 19, K, 3)
        in the wrist frame [m]."""
        P, Q = self.bodies(q)
        a, b = self.capsule_start, self.capsule_end
        local = a[:, None] + (b - a)[:, None] * u[None, :, None]  # (19, K, 3)
        body_p, body_q = P[..., self.capsule_body, None, :], Q[..., self.capsule_body, None, :]
        return body_p + quat_apply(body_q, local.expand(*q.shape[:-1], *local.shape))

    def capsule_ends(self, q: torch.Tensor) -> torch.Tensor:
        """Every collider's segment end point (..., 19, 3) in the wrist frame [m] (for a digit's distal
        capsule: the centre of its tip's hemisphere)."""
        return self.capsule_points(q, torch.ones(1, device=q.device))[..., 0, :]

    def tips(self, q: torch.Tensor) -> torch.Tensor:
        """Fingertips (..., 5, 3) (thumb..pinky) in the wrist frame [m] (``meta_hand.json``'s tip points)."""
        P, Q = self.bodies(q)
        off = self._tip_off.expand(*q.shape[:-1], 5, 3)
        return P[..., self._tip_body, :] + quat_apply(Q[..., self._tip_body, :], off)
