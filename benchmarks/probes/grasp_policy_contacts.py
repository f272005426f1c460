import sys
from pathlib import Path

import torch

from forcegrip_rl.recipes.sources import load_source, object_overrides

torch.set_printoptions(precision=2, sci_mode=False, linewidth=220)
W = 16
obj = sys.argv[1] if len(sys.argv) > 1 else "random"
src = load_source(str(Path(__file__).resolve().parents[2] / "policies" / "c1.pt"), torch.device("cpu"))
env = src.make_env(
    {"episode_length": 200, "trigger_track": [0.5] * 120, "wrist_motion": False, **object_overrides(obj)},
    W,
    torch.device("cpu"),
    11,
)
td = env.reset()
src.reset(torch.ones(W, dtype=torch.bool))
sim = env.base_env.sim
names = [
    "P1",
    "P2",
    "P3",
    "P4",
    "T3",
    "T2",
    "T1",
    "I3",
    "I2",
    "I1",
    "M3",
    "M2",
    "M1",
    "R3",
    "R2",
    "R1",
    "K3",
    "K2",
    "K1",
]
acts = []
q0 = sim.dof_pos[0].clone()
for t in range(75):
    a = src(td)
    acts.append(a["action"].detach().clone())
    out, td = env.step_and_maybe_reset(a)
    if t in (14, 20, 74):
        f = sim.contact_force / 9.81
        print("t", t, "grip", sim.grip_kgf.numpy().round(1))
        for w in range(6):
            m = f[w].norm(dim=-1)
            s = " ".join(f"{names[c]}:{(f[w, c]).numpy().round(2)}" for c in range(19) if m[c] > 0.05)
            print(f"  w{w} type {sim.object_type[w].item()} obj {(sim.object_pos[w] * 100).numpy().round(1)} | {s}")
A = torch.stack(acts)
print("mean action during hold (t<15):", A[:15].mean((0, 1)).numpy().round(2))
print("mean action after  (15..75):", A[15:].mean((0, 1)).numpy().round(2))
print("init deg", (q0 * 57.3).numpy().round(0))
print("final dof_pos deg", (sim.dof_pos[:8] * 57.3).numpy().round(0))
