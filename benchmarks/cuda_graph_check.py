"""The CUDA-graph step path against plain launches, on the GPU: same worlds, same actions, same states.

``HandSimulator.step`` replays the decision's physics steps as a CUDA graph, which reads and writes the
buffers it was captured with while the steps swap ``state_0`` and ``state_1``. With an odd number of
substeps a decision ends in the other buffer; one graph replayed from the wrong buffer drops a physics
step every decision and loses resets (found by a review on 2026-12-21, fixed by one graph per start
buffer). This runs two simulators built alike, one with ``cuda_graph`` and one without, through the same
random actions and a partial reset, for even and odd ``substeps``, and prints the largest difference of
their joint coordinates and grip. Expected: at round-off (contacts' atomic sums), every row, where the
single graph had differed by whole physics steps at odd ``substeps``. CPU has no graphs: CUDA only.

    PYTHONPATH=src python benchmarks/cuda_graph_check.py [--worlds 64] [--decisions 30] [--device cpu]
"""

from __future__ import annotations

import argparse
import sys

import torch

from forcegrip_rl.sim import HandSimulator, SimConfig


def run(
    substeps: int, cuda_graph: bool, worlds: int, decisions: int, device: str
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """The final joint coordinates (N, C), the grip per decision (T, N) [kgf] of one simulator
    (decisions of 1/30 s) and the number of CUDA graphs it captured (0: it stepped without one)."""
    cfg = SimConfig(
        num_worlds=worlds,
        device=device,
        seed=0,
        substeps=substeps,
        physics_dt=1.0 / (30 * substeps),
        cuda_graph=cuda_graph,
    )
    sim = HandSimulator(cfg)
    sim.reset()
    g = torch.Generator(device=device).manual_seed(1)
    grip = []
    for t in range(decisions):
        sim.step(torch.rand(worlds, 23, generator=g, device=device) * 2.0 - 1.5)  # mostly closing
        if t == decisions // 2:
            sim.reset(torch.arange(worlds, device=device) % 2 == 0)
        grip.append(sim.grip_kgf.clone())
    return sim._torch_state(sim.state_0)[0].clone(), torch.stack(grip), len(sim._graphs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--decisions", type=int, default=30)
    p.add_argument("--device", default="cuda", help="cuda; cpu only tries the script (no graphs there: all 0)")
    args = p.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(
            "cuda_graph_check: needs a CUDA device (CPU steps have no graph); --device cpu tries the script",
            file=sys.stderr,
        )
        return 2
    print("| substeps | graphs captured | max abs joint_q diff [rad or m] | max abs grip diff [kgf] |")
    print("|---|---|---|---|")
    rc = 0
    for substeps in (4, 3, 1):
        q_graph, grip_graph, graphs = run(substeps, True, args.worlds, args.decisions, args.device)
        q_plain, grip_plain, _ = run(substeps, False, args.worlds, args.decisions, args.device)
        dq = float((q_graph - q_plain).abs().max())
        dg = float((grip_graph - grip_plain).abs().max())
        print(f"| {substeps} | {graphs} | {dq:.3g} | {dg:.3g} |", flush=True)
        if args.device.startswith("cuda") and graphs == 0:  # the capture fell back: nothing was compared
            print(f"cuda_graph_check: no graph was captured at {substeps} substeps", file=sys.stderr)
            rc = 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
