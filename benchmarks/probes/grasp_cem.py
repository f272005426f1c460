"""CEM over one grasp synergy w (23,): the hand closes along w during the hold and regulates along w after."""

import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import holding, make_sim

torch.set_num_threads(2)
K = int(sys.argv[1]) if len(sys.argv) > 1 else 32  # candidates
J = int(sys.argv[2]) if len(sys.argv) > 2 else 6  # objects per candidate
G = int(sys.argv[3]) if len(sys.argv) > 3 else 6  # generations
objects = sys.argv[4] if len(sys.argv) > 4 else "training"
hold_time = 1.0
pol = torch.tensor(
    [
        -0.44,
        -0.67,
        -0.05,
        -0.24,
        -0.14,
        -0.11,
        -0.41,
        -0.19,
        0.02,
        -0.02,
        -0.28,
        0.31,
        0.12,
        -0.05,
        -0.24,
        -0.19,
        0.06,
        0.21,
        0.01,
        0.21,
        -0.77,
        -0.55,
        -0.01,
    ]
)
mu = pol.clone()
sd = torch.full((23,), 0.4)


def evaluate(W, seed):
    n = W.shape[0] * J
    sim = make_sim(objects, n, seed, {"hold_time": hold_time})
    w = W.repeat_interleave(J, 0)
    hold_steps = round(hold_time * 30)
    for t in range(hold_steps + 90):
        if t < hold_steps:
            cmd = torch.full((n,), 0.5)
        else:
            cmd = (
                torch.clamp(torch.tensor((t - hold_steps) / 45 * 10.0), max=10.0).expand(n)
                if t < hold_steps + 60
                else torch.full((n,), 5.0)
            )
        err = cmd - sim.grip_kgf
        touching = sim.grip_kgf > 0.1
        s = torch.where(touching, (0.1 * err).clamp(-1, 1), torch.where(err > 0, 1.0, 0.0))
        sim.step((s[:, None] * w).clamp(-1, 1))
    h = holding(sim).float().view(-1, J)
    g = sim.grip_kgf.view(-1, J)
    err = ((g - 5.0).abs() * h).sum(1) / h.sum(1).clamp_min(1)
    return h.mean(1), err


best = []
for gen in range(G):
    t0 = time.time()
    W = (mu + sd * torch.randn(K, 23)).clamp(-1, 1)
    W[0] = mu
    fit, err = evaluate(W, 1000 + gen)
    score = fit - 0.02 * err
    elite = W[score.argsort(descending=True)[: max(4, K // 5)]]
    print(
        json.dumps(
            {
                "gen": gen,
                "mu_fit": float(fit[0]),
                "best": float(fit.max()),
                "mean": float(fit.mean()),
                "s": round(time.time() - t0),
            }
        ),
        flush=True,
    )
    mu = 0.7 * elite.mean(0) + 0.3 * mu
    sd = 0.7 * elite.std(0) + 0.3 * sd
    torch.save({"mu": mu, "sd": sd, "gen": gen}, f"cem_{objects}.pt")
print("mu", [round(x, 2) for x in mu.tolist()])
