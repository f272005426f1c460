"""Forward kinematics of the ForceGrip hand in torch, from `meta_hand.json` alone (wrist frame, SI): body
poses and fingertips for batched DoF angles (action order). Each D6 joint's DoFs rotate in sequence about
their joint-frame axes. Checked against the simulator: ``python hand_fk.py`` (tips agree to 1e-4 mm)."""

import numpy as np
import torch

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.sim.rotations import quat_apply, quat_conj, quat_mul


def axis_quat(axis, ang):
    """Quaternions (..., 4) of rotations by ``ang`` (...) [rad] about the unit ``axis`` (3,)."""
    h = ang[..., None] / 2
    return torch.cat([axis * torch.sin(h), torch.cos(h)], -1)


class HandFK:
    """Batched forward kinematics; ``order="rev"`` composes each joint's DoFs in reverse (wrong: kept
    for the self-check, which shows the order matters)."""

    def __init__(self, order="seq"):
        s = load_hand_spec()
        self.s = s
        self.order = order
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)
        self.ppos, self.fpar, self.fch = f(s.joint_parent_pos), f(s.joint_frame_parent), f(s.joint_frame_child)
        self.parent = [int(p) for p in s.joint_parent_body]
        self.axes = s.joint_dof_axes
        self.tip_body = [int(b) for b in s.tip_body]
        self.tip_off = f(s.tip_offset)
        self.dof_start = []
        k = 0
        for a in self.axes:
            self.dof_start.append(k)
            k += len(a)

    def bodies(self, q):
        """q (..., 23) -> body pos (...,18,3), quat (...,18,4) in the wrist frame."""
        sh = q.shape[:-1]
        P = [torch.zeros(*sh, 3)]
        Q = [torch.tensor([0.0, 0, 0, 1]).expand(*sh, 4)]
        E = torch.eye(3)
        for j in range(len(self.axes)):
            pp, pq = P[self.parent[j]], Q[self.parent[j]]
            pos = pp + quat_apply(pq, self.ppos[j].expand(*sh, 3))
            rq = quat_mul(pq, self.fpar[j].expand(*sh, 4))
            qs = [axis_quat(E[a], q[..., self.dof_start[j] + i]) for i, a in enumerate(self.axes[j])]
            if self.order == "rev":
                qs = qs[::-1]
            for qq in qs:
                rq = quat_mul(rq, qq)
            rq = quat_mul(rq, quat_conj(self.fch[j]).expand(*sh, 4))
            P.append(pos)
            Q.append(rq)
        return torch.stack(P, -2), torch.stack(Q, -2)

    def tips(self, q):
        """Fingertips (..., 5, 3) (Thumb..Pinky) in the wrist frame for DoF angles ``q`` (..., 23)."""
        P, Q = self.bodies(q)
        return P[..., self.tip_body, :] + quat_apply(Q[..., self.tip_body, :], self.tip_off.expand(*q.shape[:-1], 5, 3))


if __name__ == "__main__":
    from forcegrip_rl.sim import HandSimulator, SimConfig

    sim = HandSimulator(SimConfig(num_worlds=4, seed=1, hold_time=100.0))
    g = torch.Generator().manual_seed(0)
    for _ in range(40):
        sim.step(torch.rand(4, 23, generator=g) * 2 - 1)
    for order in ("seq", "rev"):
        err = (HandFK(order).tips(sim.dof_pos.clone()) - sim.tip_pos).norm(dim=-1).max() * 1000
        print(order, "largest fingertip error vs the simulator [mm]:", round(float(err), 5))
