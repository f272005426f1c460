"""Policy grasps (first K decisions of each episode), then the scripted GripController regulates."""

import ast
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from forcegrip_rl.control import GripController, GripControllerConfig
from forcegrip_rl.recipes.sources import load_source, object_overrides

kw = {k: ast.literal_eval(v) for k, v in (a.split("=") for a in sys.argv[1:])}
W = kw.get("worlds", 16)
K = kw.get("k", 30)
obj = kw.get("obj", "random")
gain = kw.get("gain", 0.1)
per = 30
u = torch.cat([torch.zeros(per), torch.linspace(0, 1, 11).repeat_interleave(per)])
src = load_source(str(Path(__file__).resolve().parents[2] / "policies" / "c1.pt"), torch.device("cpu"))
env = src.make_env(
    {"episode_length": len(u) + 1, "trigger_track": u.tolist(), "wrist_motion": False, **object_overrides(obj)},
    W,
    torch.device("cpu"),
    kw.get("seed", 11),
)
sim = env.base_env.sim
ctrl = GripController(
    GripControllerConfig(gain=gain, hold_kgf=None, min_kgf=kw.get("min_kgf", 0.5), approach_rate=0.0), W, "cpu"
)
td = env.reset()
src.reset(torch.ones(W, dtype=torch.bool))
G, U, started = [], [], torch.zeros(W, dtype=torch.bool)
for t in range(len(u)):
    if t < K:
        a = src(td)
        if t == K - 1:
            ctrl.command = sim.grip_kgf.clone()  # take over from the grip the policy reached
    else:
        td.set("action", ctrl.act(sim, 10.0 * td.get("trigger").reshape(-1)))
        a = td
    out, td = env.step_and_maybe_reset(a)
    G.append(out["next", "stats", "grip_kgf"].reshape(W).clone())
    U.append(out["next", "stats", "trigger"].reshape(W).clone())
    if t > 0:
        started |= out["next", "done"].reshape(W)
G, U = torch.stack(G), torch.stack(U)
h = ~started
errs = []
tt = []
gg = []
for k in range(11):
    sl = slice(per + k * per + 9, per + (k + 1) * per)
    g, tg = G[sl][:, h], 10 * U[sl][:, h]
    errs.append(round(float((g - tg).abs().median()), 2) if g.numel() else None)
    tt.append(tg.flatten())
    gg.append(g.flatten())
t_, g_ = torch.cat(tt), torch.cat(gg)
r = float(torch.corrcoef(torch.stack([t_, g_]))[0, 1]) if g_.numel() > 2 else None
print(kw, "holding", float(h.float().mean()), "r", r and round(r, 3), "errs", errs)
