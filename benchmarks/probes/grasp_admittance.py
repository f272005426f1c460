"""Compliant wrist during the hold: the wrist moves against the net contact force on the (kinematic) object,
so the grasp settles where a free object would sit; wrist still after the release. Then staircase."""

import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import make_sim
from probe_common import move_wrist, staircase_summary

from forcegrip_rl.control import GripController, GripControllerConfig

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 16)
hold = kw.get("hold", 2.0)
objects = kw.get("objects", "training")
alpha = kw.get("alpha", 3e-4)
vmax = kw.get("step", 0.003)
hold_kgf = kw.get("hold_kgf", 1.0)
gain = kw.get("gain", 0.1)

mode = kw.get("mode", "pinch")
fing = kw.get("fingers", 0.0)
THUMB = torch.zeros(23)
THUMB[[0, 1, 3, 4]] = torch.tensor([-0.44, -0.67, -0.24, -0.14])
PINKY = torch.zeros(23)
PINKY[[17, 19, 20, 21]] = torch.tensor([0.21, 0.21, -0.77, -0.55])
FING = torch.zeros(23)
FING[[6, 10, 14]] = -1.0
physics = {"hold_time": hold}
if "mu" in kw:  # the hand's Coulomb friction (MuJoCo combines it with the object's 1.0 by max)
    from forcegrip_rl.sim import HandConfig

    physics["hand"] = HandConfig(friction=kw["mu"])
sim = make_sim(objects, W, kw.get("seed", 777), physics)
ctrl = GripController(GripControllerConfig(hold_kgf=hold_kgf, gain=gain), num_worlds=W)
hs = round(hold * 30)
q0 = sim.wrist_quat_w.clone()
shift_tot = torch.zeros(W, 3)
grips = []
T = hs + 12 * 30
for t in range(T):
    if t < hs - 3:
        f_obj = -sim.contact_force.sum(1)  # (W,3) wrist frame, on the object [N]
        d = alpha * f_obj
        n = d.norm(dim=1, keepdim=True).clamp_min(1e-9)
        d = d * (n.clamp_max(vmax) / n)
        move = -d  # wrist displacement in its own frame
        move_wrist(sim, sim.wrist_pos_w.clone(), q0, move)
        shift_tot += move
    k = (t - hs) // 30 - 1
    cmd = torch.full((W,), 0.0 if k < 0 else 10.0 * min(k, 10) / 10)
    if mode in ("fist", "thumb_last"):
        a = ctrl.act(sim, cmd)
        if mode == "thumb_last":  # the thumb waits until three fingers touch
            f = sim.contact_force.norm(dim=-1) / 9.81
            touching = (
                torch.stack([f[:, c].sum(1) for c in ((7, 8, 9), (10, 11, 12), (13, 14, 15), (16, 17, 18))], 1) > 0.1
            )
            a[:, :5] *= (touching.sum(1) >= 3).float()[:, None]
    else:
        c = torch.where(sim.held, hold_kgf, cmd.clamp_min(0.5))
        f = sim.contact_force.norm(dim=-1) / 9.81
        own = torch.stack([f[:, 4:7].sum(1), f[:, 16:19].sum(1)], 1)  # thumb, pinky [kgf]
        err = c[:, None] / 2 - own
        reg = (gain * err).clamp(-1, 1)
        s_ = torch.where(own > 0.1, reg, torch.where(err > 0, 1.0, 0.0))
        a = s_[:, :1] * THUMB + s_[:, 1:] * PINKY + fing * FING
    sim.step(a.clamp(-1, 1))
    if t in (hs // 2, hs - 1):
        print(
            "net on object, wrist frame, median [kgf]",
            (-sim.contact_force.sum(1) / 9.81).median(0).values.numpy().round(3),
        )
        print(
            t,
            "grip med",
            round(float(sim.grip_kgf.median()), 3),
            "net med kgf",
            round(float(sim.contact_force.sum(1).norm(dim=-1).median() / 9.81), 3),
            "shift med cm",
            round(float(shift_tot.norm(dim=1).median() * 100), 2),
        )
    grips.append(sim.grip_kgf.clone())
# holding relative to the object's position relative to the (moved) hand at release
h = (sim.object_pos - (sim.object_spawn_pos - shift_tot)).norm(dim=1) < 0.1
errs, r = staircase_summary(grips, h, hs)
print(kw, "holding", float(h.float().mean()), "errs", errs, "r", r)
