"""Wrist approach during the hold so the object centre sits at P (wrist frame), then thumb+index(+middle) pinch."""
import ast, sys
from pathlib import Path
import torch
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import make_sim
from probe_common import move_wrist, staircase_summary
from forcegrip_rl.control import GripController, GripControllerConfig, DIGIT_DOFS

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 32); hold = kw.get("hold", 1.5); objects = kw.get("objects", "training")
P = torch.tensor(kw.get("P", (-0.115, -0.075, 0.01)))
digits = kw.get("digits", (0, 1))
move_s = kw.get("move", 0.6); staircase = kw.get("stair", True)
gain = kw.get("gain", 0.1)

sim = make_sim(objects, W, kw.get("seed", 777), {"hold_time": hold})
ctrl = GripController(GripControllerConfig(hold_kgf=kw.get("hold_kgf", 0.5), gain=gain), num_worlds=W)
mask = torch.zeros(23)
for d in digits: mask[list(DIGIT_DOFS[d])] = 1
hs = round(hold * 30); ms = round(move_s * 30)
obj0 = sim.object_pos.clone()
shift = obj0 - P
p0 = sim.wrist_pos_w.clone(); q0 = sim.wrist_quat_w.clone()
grips = []
T = hs + (12 * 30 if staircase else 90)
for t in range(T):
    if t < ms:
        move_wrist(sim, p0, q0, shift, done=t, span=ms)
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
errs, r = staircase_summary(grips, h, hs)
print(kw, "holding", float(h.float().mean()), "errs", errs, "r", r)
