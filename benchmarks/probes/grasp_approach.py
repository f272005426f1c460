"""Scripted grasp with an approach: during the hold the wrist slides (its own frame) so that the object
sits under the palm centre, then the fingers close; after the release the wrist is still."""

import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import holding, make_sim
from probe_common import move_wrist, staircase_summary

from forcegrip_rl.control import GripController, GripControllerConfig

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 32)
hold = kw.get("hold", 1.5)
objects = kw.get("objects", "training")
target_x = kw.get("tx", -0.05)
dy = kw.get("dy", 0.0)
move_s = kw.get("move", 0.6)
staircase = kw.get("stair", False)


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
grips, holds = [], []
T = hs + (12 * 30 if staircase else 90)
for t in range(T):
    if t < ms:
        move_wrist(sim, p0, q0, shift, done=t, span=ms)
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
    errs, r = staircase_summary(grips, h, hs)
    print("staircase errs", errs, "r", r)
