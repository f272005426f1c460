"""What the wrist-moving grasp probes share: a quaternion rotation, one decision of wrist travel, and
the staircase summary (all wrist-frame displacements, the simulator's xyzw quaternions)."""

import torch


def qrot(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``v`` (..., 3) rotated by the unit quaternions ``q`` (..., 4), xyzw."""
    u, s = q[..., :3], q[..., 3:4]
    return (
        2 * (u * v).sum(-1, keepdim=True) * u
        + (s * s - (u * u).sum(-1, keepdim=True)) * v
        + 2 * s * torch.cross(u, v, dim=-1)
    )


def move_wrist(sim, start: torch.Tensor, q0: torch.Tensor, step: torch.Tensor, done: float = 0.0, span: float = 1.0):
    """Fill the next decision's wrist trajectory: from ``start`` (world, (N, 3)) the wrist travels the
    wrist-frame displacement ``step`` (N, 3) spread evenly over ``span`` decisions, of which ``done``
    have passed (the fraction reached at each physics step is (done + (s + 1) / S) / span); the
    orientation stays ``q0``."""
    S, dt = sim.cfg.substeps, sim.cfg.physics_dt
    for s in range(S):
        sim.wrist_traj["pos"][:, s] = start + qrot(q0, step * (done + (s + 1) / S) / span)
        sim.wrist_traj["lin_vel"][:, s] = qrot(q0, step / (span * S * dt))
        sim.wrist_traj["quat"][:, s] = q0
        sim.wrist_traj["ang_vel"][:, s] = 0


def staircase_summary(grips: list[torch.Tensor], holding: torch.Tensor, release: int):
    """Median |grip - level| per level (kgf, holding worlds, after 0.3 s of each 1 s level) and Pearson
    r for the staircase 0..10 kgf that starts 1 s after the decision ``release``."""
    G = torch.stack(grips)
    errs, tt, gg = [], [], []
    for k in range(11):
        g = G[release + 30 * (k + 1) + 9 : release + 30 * (k + 2)][:, holding]
        errs.append(round(float((g - k).abs().median()), 2) if g.numel() else None)
        tt.append(torch.full_like(g, float(k)).flatten())
        gg.append(g.flatten())
    t_, g_ = torch.cat(tt), torch.cat(gg)
    r = float(torch.corrcoef(torch.stack([t_, g_]))[0, 1]) if g_.numel() > 2 else None
    return errs, r
