"""Per-episode grasp search: does a closing rule chosen for each scene hold where no fixed rule does?

Each of ``E`` episodes is simulated ``K`` times at once (``SimConfig.episode_group = K``: the K worlds of
a block start the same scene). A cross-entropy search over the controller's parameters, per episode,
scores each candidate on a trigger-independent test profile (``profile='ramp'``: 1 s grasp, 0 -> 10 kgf
in 3 s, 1 s at 10 kgf, back to 0 in 3 s; ``profile='steps'``: 1 s grasp, steps of 2 kgf every 0.5 s to
10 kgf, back to 0 in 2 s, 1 s at 0; holding first, then the mean |grip - command|). The best
candidate of each episode is then executed on the grip-physics issue's staircase in a fresh simulator
with E worlds and the same seed (the same scenes: block b = world b), wrist still after the hold.

Controller, per world, with the parameters p of its candidate:
- ``mode='syn'`` (23 values): the hand closes and regulates along one synergy w = p[:23] (as
  ``grasp_cem.py``): action = s * w, s = 0.1 x grip error once touching, 1 before.
- ``mode='pd'`` (28): the same synergy, but each digit regulates by its own term: the grip error plus
  ``beta`` x (its share a_d of the digits' force - its force), shares a = softmax(3 p[23:28]).
- ``mode='pdw'`` (31): ``pd`` plus a wrist shift p[28:31] x ``shift`` [m] (wrist frame) during the first
  0.4 s of the hold, so the search can also place the hand relative to the object.
Holding: the object within 10 cm of where it sat (wrist frame) at the release.

    python grasp_search.py E=8 K=32 gens=5 mode=pd [objects=training|can] [seed=3] [device=cuda]
"""

import sys
import time
from pathlib import Path

import torch
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from grip_range import SETS
from probe_common import move_wrist, staircase_summary

from forcegrip_rl.control import DIGIT_CAPSULES, DIGIT_DOFS
from forcegrip_rl.sim.objects import ObjectConfig
from forcegrip_rl.sim.simulator import HandSimulator, SimConfig

wp.config.quiet = True
torch.set_num_threads(2)
args = dict(a.split("=") for a in sys.argv[1:])
E, K = int(args.get("E", 8)), int(args.get("K", 32))
objects, seed, gens = args.get("objects", "training"), int(args.get("seed", 3)), int(args.get("gens", 5))
mode, beta, gain, shift = (
    args.get("mode", "pd"),
    float(args.get("beta", 0.5)),
    float(args.get("gain", 0.1)),
    float(args.get("shift", 0.03)),
)
profile, device = args.get("profile", "ramp"), args.get("device", "cpu")
P = {"syn": 23, "pd": 28, "pdw": 31}[mode]
POLICY_HOLD = torch.tensor(  # the shipped C1 policy's mean action during the hold (grasp_cem.py's start)
    [-0.44, -0.67, -0.05, -0.24, -0.14, -0.11, -0.41, -0.19, 0.02, -0.02, -0.28, 0.31]
    + [0.12, -0.05, -0.24, -0.19, 0.06, 0.21, 0.01, 0.21, -0.77, -0.55, -0.01]
)
DIGIT_OF_DOF = torch.zeros(5, 23)
for d, idx in enumerate(DIGIT_DOFS):
    DIGIT_OF_DOF[d, list(idx)] = 1
DIGIT_OF_DOF[0, 5] = 1  # the DoFs that do not flex a digit move with its neighbour's term
DIGIT_OF_DOF[1, [5, 9]] = 1
DIGIT_OF_DOF[2, 13] = 1
DIGIT_OF_DOF[3, [17, 18, 19]] = 1
CAPSULE_OF_DIGIT = torch.zeros(19, 5)
for d, idx in enumerate(DIGIT_CAPSULES):
    CAPSULE_OF_DIGIT[list(idx), d] = 1


def staircase(t):
    return 0.0 if t < 30 else float((t - 30) // 30)


def ramp(t):
    for length, f in (
        (30, lambda s: 0.0),
        (90, lambda s: 10 * s / 90),
        (30, lambda s: 10.0),
        (90, lambda s: 10 - 10 * s / 90),
    ):
        if t < length:
            return f(t)
        t -= length
    return 0.0


def steps(t):  # 1 s grasp, 0, 2, .., 10 kgf for 0.5 s each, back to 0 in 2 s, 1 s at 0
    if t < 30:
        return 0.0
    if t < 120:
        return 2.0 * ((t - 30) // 15)
    return max(0.0, 10.0 - 10.0 * (t - 120) / 60)


PROFILES = {"ramp": (ramp, 270), "steps": (steps, 210), "staircase": (staircase, 360)}


def act(sim, p, target):
    cmd = torch.where(sim.held, 0.5, torch.full((p.shape[0],), max(0.5, target), device=p.device))
    err = cmd - sim.grip_kgf
    w = p[:, :23]
    if mode == "syn":
        s = torch.where(sim.grip_kgf > 0.1, (gain * err).clamp(-1, 1), (err > 0).float())
        return (s[:, None] * w).clamp(-1, 1)
    share = torch.softmax(3 * p[:, 23:28], 1)
    digit = (sim.contact_force.norm(dim=-1) / 9.81) @ CAPSULE_OF_DIGIT
    e = err[:, None] + beta * (share * digit.sum(1, keepdim=True) - digit)
    s = torch.where(digit > 0.05, (gain * e).clamp(-1, 1), (err[:, None] > 0).float())
    return (w * (s @ DIGIT_OF_DOF)).clamp(-1, 1)


def rollout(sim, p, f, T):
    n = p.shape[0]
    held, err_sum, grips = torch.ones(n, dtype=torch.bool, device=p.device), torch.zeros(n, device=p.device), []
    p0, q0, ref = sim.wrist_pos_w.clone(), sim.wrist_quat_w.clone(), sim.object_pos.clone()
    for t in range(T):
        if mode == "pdw" and t < 12:
            move_wrist(sim, p0, q0, p[:, 28:31] * shift, done=t, span=12)
        sim.step(act(sim, p, f(t)))
        if t == round(sim.cfg.hold_time / sim.cfg.decision_dt) - 1:
            ref = sim.object_pos.clone()
        held &= (sim.object_pos - ref).norm(dim=1) < 0.1
        grips.append(sim.grip_kgf.clone())
        if t >= 30:
            err_sum += (sim.grip_kgf - max(0.5, f(t))).abs() * held
    return held, err_sum, torch.stack(grips)


t0 = time.time()
obj = ObjectConfig(**SETS[objects])
search = HandSimulator(SimConfig(num_worlds=E * K, seed=seed, episode_group=K, object=obj, device=device))
dev = search.torch_device
DIGIT_OF_DOF, CAPSULE_OF_DIGIT, POLICY_HOLD = DIGIT_OF_DOF.to(dev), CAPSULE_OF_DIGIT.to(dev), POLICY_HOLD.to(dev)
rng = torch.Generator(device=dev).manual_seed(seed)
mu = torch.cat([POLICY_HOLD, torch.zeros(P - 23, device=dev)]).expand(E, P).clone()
sd = torch.full((E, P), 0.4, device=dev)
best, best_score = mu.clone(), torch.full((E,), -1e9, device=dev)
f, T = PROFILES[profile]
for g in range(gens):
    W = (mu[:, None] + sd[:, None] * torch.randn(E, K, P, generator=rng, device=dev)).clamp(-1, 1)
    W[:, 0] = best
    search.generator.manual_seed(seed)  # the same scenes again
    search.reset()
    held, err_sum, _ = rollout(search, W.view(E * K, P), f, T)
    score = (1000 * held.float() - err_sum / T).view(E, K)
    top, at = score.max(1)
    better = top > best_score
    best_score = torch.where(better, top, best_score)
    best[better] = W[torch.arange(E, device=dev), at][better]
    elite = torch.gather(W, 1, score.argsort(1, descending=True)[:, :6, None].expand(-1, -1, P))
    mu, sd = 0.7 * elite.mean(1) + 0.3 * mu, (0.7 * elite.std(1) + 0.3 * sd).clamp_min(0.05)
    print(
        f"generation {g}: candidates holding {held.float().mean():.3f}, episodes with a holding candidate so far "
        f"{(best_score > 500).float().mean():.3f} ({time.time() - t0:.0f} s)",
        flush=True,
    )
run = HandSimulator(SimConfig(num_worlds=E, seed=seed, object=obj, device=device))
assert torch.equal(run.object_size, search.object_size[::K]), "the executed scenes differ from the searched ones"
held, _, G = rollout(run, best, staircase, 360)
errs, r = staircase_summary(list(G.cpu()), held.cpu(), release=0)  # levels from 1 s after the start
found = best_score > 500
print(
    f"staircase: holding {held.float().mean():.3f}; searched {found.float().mean():.3f}, of which executed {held[found].float().mean():.3f}"
)
print(f"median |grip - 10 u| per level (kgf): {errs}, r = {r}, {time.time() - t0:.0f} s")
