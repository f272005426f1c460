"""Wrist approach during the hold so the object centre sits at P (wrist frame), then a pinch with ``digits``.
``split=True``: each digit regulates its own force to an equal share of the command (instead of all by
the total grip); ``admit=A``: after the approach the wrist yields to the net contact force on the held
object, A m per N (at most 3 mm per decision), until 0.1 s before the release."""

import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import make_sim
from probe_common import move_wrist, staircase_summary

from forcegrip_rl.control import DIGIT_DOFS, GripController, GripControllerConfig

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 32)
hold = kw.get("hold", 1.5)
objects = kw.get("objects", "training")
P = torch.tensor(kw.get("P", (-0.115, -0.075, 0.01)))
digits = kw.get("digits", (0, 1))
move_s = kw.get("move", 0.6)
staircase = kw.get("stair", True)
gain = kw.get("gain", 0.1)
split = kw.get("split", False)
admit = kw.get("admit", 0.0)
from forcegrip_rl.control import DIGIT_CAPSULES

# closing direction of each digit (action per unit of closing): every flexion DoF at -1, or with
# synergy='policy' the thumb's and pinky's mean hold actions of the shipped policy (thumb swing, pinky curl)
CLOSE = {d: torch.zeros(23).index_fill_(0, torch.tensor(DIGIT_DOFS[d]), -1.0) for d in range(5)}
if kw.get("synergy") == "policy":
    CLOSE[0] = torch.zeros(23).index_put_((torch.tensor([0, 1, 3, 4]),), torch.tensor([-0.44, -0.67, -0.24, -0.14]))
    CLOSE[4] = torch.zeros(23).index_put_((torch.tensor([17, 19, 20, 21]),), torch.tensor([0.21, 0.21, -0.77, -0.55]))

sim = make_sim(objects, W, kw.get("seed", 777), {"hold_time": hold})
ctrl = GripController(GripControllerConfig(hold_kgf=kw.get("hold_kgf", 0.5), gain=gain), num_worlds=W)
mask = torch.zeros(23)
for d in digits:
    mask[list(DIGIT_DOFS[d])] = 1
hs = round(hold * 30)
ms = round(move_s * 30)
obj0 = sim.object_pos.clone()
shift = obj0 - P
p0 = sim.wrist_pos_w.clone()
q0 = sim.wrist_quat_w.clone()
grips = []
T = hs + (12 * 30 if staircase else 90)
for t in range(T):
    if t < ms:
        move_wrist(sim, p0, q0, shift, done=t, span=ms)
    elif admit and t < hs - 3:
        step = admit * sim.contact_force.sum(1)  # minus the net force on the object, times A [m]
        n = step.norm(dim=1, keepdim=True).clamp_min(1e-9)
        step = step * (n.clamp_max(0.003) / n)
        move_wrist(sim, sim.wrist_pos_w.clone(), q0, step)
        shift = shift + step
    k = (t - hs) // 30 - 1
    cmd = torch.full((W,), 0.0 if k < 0 else 10.0 * min(k, 10) / 10)
    if t < ms:
        a = torch.zeros(W, 23)
    elif split:
        c = torch.where(sim.held, ctrl.cfg.hold_kgf, cmd.clamp_min(ctrl.cfg.min_kgf))
        f = sim.contact_force.norm(dim=-1) / 9.81
        a = torch.zeros(W, 23)
        for d in digits:
            own = f[:, list(DIGIT_CAPSULES[d])].sum(1)
            err = c / len(digits) - own
            act = torch.where(own > 0.1, (gain * err).clamp(-1, 1), torch.where(err > 0, 1.0, 0.0))
            a += act[:, None] * CLOSE[d]
    else:
        a = ctrl.act(sim, cmd) * mask
    sim.step(a)
    if t == hs - 1:
        print(
            "at release: grip med",
            float(sim.grip_kgf.median()),
            "net med",
            float(sim.contact_force.sum(1).norm(dim=-1).median() / 9.81),
            "obj-P med cm",
            float(((sim.object_pos - P).norm(dim=1) * 100).median()),
        )
    grips.append(sim.grip_kgf.clone())
rel = sim.object_pos - (obj0 - shift)
h = rel.norm(dim=1) < 0.1
errs, r = staircase_summary(grips, h, hs)
print(kw, "holding", float(h.float().mean()), "errs", errs, "r", r)
