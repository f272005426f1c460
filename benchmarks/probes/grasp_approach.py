"""Scripted grasp with an approach: during the hold the wrist slides (its own frame) so that the object
sits under the palm centre, then the fingers close; after the release the wrist is still."""

import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import holding, make_sim

from forcegrip_rl.control import GripController, GripControllerConfig

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 32)
hold = kw.get("hold", 1.5)
objects = kw.get("objects", "training")
target_x = kw.get("tx", -0.05)
dy = kw.get("dy", 0.0)
move_s = kw.get("move", 0.6)
staircase = kw.get("stair", False)


def qrot(q, v):  # xyzw
    u, s = q[..., :3], q[..., 3:4]
    return (
        2 * (u * v).sum(-1, keepdim=True) * u
        + (s * s - (u * u).sum(-1, keepdim=True)) * v
        + 2 * s * torch.cross(u, v, dim=-1)
    )


sim = make_sim(objects, W, kw.get("seed", 777), {"hold_time": hold})
ctrl = GripController(GripControllerConfig(hold_kgf=kw.get("hold_kgf", 0.5)), num_worlds=W)
hs = round(hold * 30)
ms = round(move_s * 30)
obj0 = sim.object_pos.clone()  # wrist frame at reset
shift = torch.zeros(W, 3)
shift[:, 0] = obj0[:, 0] - target_x
shift[:, 1] = -dy  # wrist displacement, wrist frame
p0 = sim.wrist_pos_w.clone()
q0 = sim.wrist_quat_w.clone()
S = sim.cfg.substeps
dt = sim.cfg.physics_dt
grips, holds = [], []
T = hs + (12 * 30 if staircase else 90)
for t in range(T):
    if t < ms:
        for s in range(S):
            frac = (t * S + s + 1) / (ms * S)
            sim.wrist_traj["pos"][:, s] = p0 + qrot(q0, shift * frac)
            sim.wrist_traj["lin_vel"][:, s] = qrot(q0, shift / (ms * S * dt))
            sim.wrist_traj["quat"][:, s] = q0
            sim.wrist_traj["ang_vel"][:, s] = 0
    closing = t >= ms
    if staircase:
        k = (t - hs) // 30 - 1
        cmd = torch.full((W,), 0.0 if k < 0 else 10.0 * min(k, 10) / 10)
    else:
        cmd = (
            torch.full((W,), 0.5)
            if t < hs
            else (torch.full((W,), min((t - hs) / 45 * 10, 10.0)) if t < hs + 60 else torch.full((W,), 5.0))
        )
    a = ctrl.act(sim, cmd) if closing else torch.zeros(W, 23)
    sim.step(a)
    if t == hs - 1:
        print(
            "at release: object in wrist frame x,y (cm) median",
            (sim.object_pos[:, :2] * 100).median(0).values.numpy().round(1),
            "grip med",
            float(sim.grip_kgf.median()),
        )
    grips.append(sim.grip_kgf.clone())
    holds.append(holding(sim) & ((sim.wrist_pos_w - p0).norm(dim=1) < 1))
# holding: object within 10 cm of its spawn point in the world? holding() uses wrist-frame spawn pos; recompute vs moved hand
rel = sim.object_pos - (obj0 - shift)
h = rel.norm(dim=1) < 0.1
print(kw, "holding", float(h.float().mean()), "grip med", float(sim.grip_kgf[h].median()) if h.any() else None)
if staircase:
    G = torch.stack(grips)  # T, W
    errs = []
    tt, gg = [], []
    for k in range(11):
        a0 = hs + 30 * (k + 1) + 9
        a1 = hs + 30 * (k + 2)
        g = G[a0:a1][:, h]
        errs.append(round(float((g - k).abs().median()), 2) if g.numel() else None)
        tt.append(torch.full_like(g, float(k)).flatten())
        gg.append(g.flatten())
    t_, g_ = torch.cat(tt), torch.cat(gg)
    r = float(torch.corrcoef(torch.stack([t_, g_]))[0, 1]) if g_.numel() > 2 else None
    print("staircase errs", errs, "r", r)
