import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import holding, make_sim

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
kb = kw.get("kb", 0.5)
fingers = kw.get("fingers", 0.0)
hold_time = kw.get("hold", 1.0)
W = kw.get("worlds", 32)
objects = kw.get("objects", "training")
thumb = torch.zeros(23)
thumb[[0, 1, 3, 4]] = torch.tensor([-0.44, -0.67, -0.24, -0.14])
pinky = torch.zeros(23)
pinky[[17, 19, 20, 21]] = torch.tensor([0.21, 0.21, -0.77, -0.55])
fing = torch.zeros(23)
fing[[6, 10, 14]] = -1.0
fing[[11]] = 0.3
sim = make_sim(objects, W, 777, {"hold_time": hold_time})
hs = round(hold_time * 30)
for t in range(hs + 90):
    cmd = (
        torch.full((W,), 0.5)
        if t < hs
        else (torch.full((W,), min((t - hs) / 45 * 10, 10.0)) if t < hs + 60 else torch.full((W,), 5.0))
    )
    err = cmd - sim.grip_kgf
    f = sim.contact_force
    fz = (-f.sum(1))[:, 2] / 9.81  # net on object along z [kgf]
    tmag = f[:, 4:7].norm(dim=-1).sum(1) / 9.81
    kmag = f[:, 16:19].norm(dim=-1).sum(1) / 9.81
    reg = (0.1 * err).clamp(-1, 1)
    ts = torch.where(tmag > 0.1, reg + kb * fz, torch.where(err > 0, 1.0, 0.0))
    ks = torch.where(kmag > 0.1, reg - kb * fz, torch.where(err > 0, 1.0, 0.0))
    fs = torch.full((W,), fingers if t < hs else 0.0)
    a = ts[:, None].clamp(-1, 1) * thumb + ks[:, None].clamp(-1, 1) * pinky + fs[:, None] * fing
    sim.step(a.clamp(-1, 1))
h = holding(sim)
print(kw, "holding", float(h.float().mean()), "grip med", float(sim.grip_kgf[h].median()) if h.any() else None)
