"""Wrist approach during the hold so the object centre sits at P (wrist frame), then thumb+index(+middle) pinch."""
import ast, sys
from pathlib import Path
import torch
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import make_sim
from forcegrip_rl.control import GripController, GripControllerConfig, DIGIT_DOFS

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 32); hold = kw.get("hold", 1.5); objects = kw.get("objects", "training")
P = torch.tensor(kw.get("P", (-0.115, -0.075, 0.01)))
digits = kw.get("digits", (0, 1))
move_s = kw.get("move", 0.6); staircase = kw.get("stair", True)
gain = kw.get("gain", 0.1)

def qrot(q, v):
    u, s = q[..., :3], q[..., 3:4]
    return 2 * (u * v).sum(-1, keepdim=True) * u + (s * s - (u * u).sum(-1, keepdim=True)) * v + 2 * s * torch.cross(u, v, dim=-1)

sim = make_sim(objects, W, kw.get("seed", 777), {"hold_time": hold})
ctrl = GripController(GripControllerConfig(hold_kgf=kw.get("hold_kgf", 0.5), gain=gain), num_worlds=W)
mask = torch.zeros(23)
for d in digits: mask[list(DIGIT_DOFS[d])] = 1
hs = round(hold * 30); ms = round(move_s * 30)
obj0 = sim.object_pos.clone()
shift = obj0 - P
p0 = sim.wrist_pos_w.clone(); q0 = sim.wrist_quat_w.clone()
S = sim.cfg.substeps; dt = sim.cfg.physics_dt
grips = []
T = hs + (12 * 30 if staircase else 90)
for t in range(T):
    if t < ms:
        for s in range(S):
            frac = (t * S + s + 1) / (ms * S)
            sim.wrist_traj["pos"][:, s] = p0 + qrot(q0, shift * frac)
            sim.wrist_traj["lin_vel"][:, s] = qrot(q0, shift / (ms * S * dt))
            sim.wrist_traj["quat"][:, s] = q0
            sim.wrist_traj["ang_vel"][:, s] = 0
    elif t == ms:
        for s in range(S):
            sim.wrist_traj["lin_vel"][:, s] = 0
    k = (t - hs) // 30 - 1
    cmd = torch.full((W,), 0.0 if k < 0 else 10.0 * min(k, 10) / 10)
    a = ctrl.act(sim, cmd) * mask if t >= ms else torch.zeros(W, 23)
    sim.step(a)
    if t == hs - 1:
        print("at release: grip med", float(sim.grip_kgf.median()), "net med", float(sim.contact_force.sum(1).norm(dim=-1).median()/9.81),
              "obj-P med cm", float(((sim.object_pos - P).norm(dim=1)*100).median()))
    grips.append(sim.grip_kgf.clone())
rel = sim.object_pos - (obj0 - shift)
h = rel.norm(dim=1) < 0.1
G = torch.stack(grips)
errs, tt, gg = [], [], []
for k in range(11):
    a0 = hs + 30 * (k + 1) + 9; a1 = hs + 30 * (k + 2)
    g = G[a0:a1][:, h]
    errs.append(round(float((g - k).abs().median()), 2) if g.numel() else None)
    tt.append(torch.full_like(g, float(k)).flatten()); gg.append(g.flatten())
t_, g_ = torch.cat(tt), torch.cat(gg)
r = float(torch.corrcoef(torch.stack([t_, g_]))[0, 1]) if g_.numel() > 2 else None
print(kw, "holding", float(h.float().mean()), "errs", errs, "r", r)
