"""Which world-steps make the solver's iteration tail (training-throughput issue, 2026-12-21).

Records the sweep's scripted load (``benchmarks/solver_sweep.py``: C6's last stage, 64 worlds, 10 + 60
decisions), replays it on the baseline solver settings and splits the MuJoCo solver iterations of each
world at each decision's last physics step by the world's state: reset this decision, object released
this decision, still kinematic (before its release), free afterwards (by grip force band).
Usage (project root): ``PYTHONPATH=src python benchmarks/probes/iteration_tail_by_state.py [RECIPE]``.
"""

import argparse
import sys
from pathlib import Path

import torch
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import solver_sweep  # benchmarks/ is not a package

wp.config.quiet = True
args = argparse.Namespace(
    worlds=64, decisions=60, burn_in=10, warmup=1, device="cpu", curriculum="C6", epoch=None, seed=0,
    recipe=sys.argv[1] if len(sys.argv) > 1 else None,
)  # fmt: skip
rec = solver_sweep.record_load(args)
sim = solver_sweep.build_sim(rec["cfg"], {s.name: s for s in solver_sweep.full_grid()}["baseline"])
niter = wp.to_torch(sim.solver.mjw_data.solver_niter)
# the worlds reset before each step
reset_before, pending = [], torch.zeros(args.worlds, dtype=torch.bool)
for kind, mask, _ in rec["calls"]:
    if kind == "reset":
        pending |= True if mask is None else mask.cpu().view(-1).bool()
    else:
        reset_before.append(pending)
        pending = torch.zeros(args.worlds, dtype=torch.bool)
its, kinematic, grips = [], [], []


def on_step(d: int) -> None:
    its.append(niter.cpu().float().clone())
    kinematic.append(sim.held.cpu().clone())
    grips.append(sim.grip_kgf.cpu().clone())


solver_sweep.reset_counters(sim)
solver_sweep.replay(sim, rec["calls"], args, on_step=on_step)
it, kin, grip = (torch.stack(x) for x in (its, kinematic, grips))
reset = torch.stack(reset_before)
released = torch.zeros_like(kin)
released[1:] = kin[:-1] & ~kin[1:]
window = slice(args.burn_in, None)
it, kin, grip, reset, released = (x[window] for x in (it, kin, grip, reset, released))
free = ~kin & ~reset & ~released
tail = it >= 10
print(f"recipe {args.recipe or 'default'}: {it.numel()} world-steps, mean {it.mean():.2f}, {int(tail.sum())} at >= 10")
states = [("reset this decision", reset), ("released this decision", released), ("kinematic", kin & ~reset)]
states += [
    (f"free, grip {lo}-{hi} kgf", free & (grip >= lo) & (grip < hi)) for lo, hi in ((0, 0.5), (0.5, 3), (3, 6), (6, 99))
]
for name, m in states:
    if m.any():
        x = it[m]
        print(
            f"{name:24s} n={int(m.sum()):5d} mean={x.mean():.2f} p99={x.quantile(0.99):.0f} max={x.max():.0f} >=10: {int((x >= 10).sum())}"
        )
