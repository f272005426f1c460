"""The CUDA-graph step path against plain launches, on the GPU: same worlds, same actions, same states.

``HandSimulator.step`` replays the decision's physics steps as a CUDA graph, which reads and writes the
buffers it was captured with while the steps swap ``state_0`` and ``state_1``. With an odd number of
substeps a decision ends in the other buffer; one graph replayed from the wrong buffer drops a physics
step every decision and loses resets (found by a review on 2026-12-21, fixed by one graph per start
buffer). This runs two simulators built alike, one with ``cuda_graph`` and one without, through the same
random actions and a partial reset, for even and odd ``substeps``, and prints the largest difference of
their joint coordinates over the first ``EARLY`` decisions and at the end, and of the grip over the run,
beside the same numbers for two plain runs (the noise floor: contacts' atomic sums make GPU runs differ in
the last bits, and contacts amplify that over decisions). A decision that captures a graph runs the plain
launches' work once, so a graph is first replayed at the second decision (even ``substeps``) or the third
and fourth (odd: one graph per start buffer); a wrong replay moves every world by a physics step from
there on, while chaos starts at round-off and grows. Expected: graph and plain alike over the first
decisions and within the noise floor's growth after. CPU has no graphs: CUDA only.
(2026-12-21, H100, the earlier two columns only: 0.072 rad / 0.0044 kgf at 4 substeps, 1.81 / 10.9 at 3,
3.47 / 9.65 at 1, without a floor to tell chaos from a wrong graph.)

    PYTHONPATH=src python benchmarks/cuda_graph_check.py [--worlds 64] [--decisions 30] [--device cpu]
"""

from __future__ import annotations

import argparse
import sys

import torch

from forcegrip_rl.sim import HandSimulator, SimConfig

EARLY = 5
"""Decisions compared one by one: they include the first replays of both graphs of an odd ``substeps``."""


def run(
    substeps: int, cuda_graph: bool, worlds: int, decisions: int, device: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """The joint coordinates after each of the first ``EARLY`` decisions (EARLY, N, C) and after the last
    (N, C), the grip per decision (T, N) [kgf] of one simulator (decisions of 1/30 s) and the number of
    CUDA graphs it captured (0: it stepped without one)."""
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
    grip, q_early = [], []
    for t in range(decisions):
        sim.step(torch.rand(worlds, 23, generator=g, device=device) * 2.0 - 1.5)  # mostly closing
        if t == decisions // 2:
            sim.reset(torch.arange(worlds, device=device) % 2 == 0)
        grip.append(sim.grip_kgf.clone())
        if t < EARLY:
            q_early.append(sim._torch_state(sim.state_0)[0].clone())
    return torch.stack(q_early), sim._torch_state(sim.state_0)[0].clone(), torch.stack(grip), len(sim._graphs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--decisions", type=int, default=30)
    p.add_argument("--device", default="cuda", help="cuda; cpu only tries the script (no graphs there: all 0)")
    args = p.parse_args(argv)
    if args.decisions < EARLY:
        p.error(f"--decisions must be at least {EARLY} (the decisions compared one by one)")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(
            "cuda_graph_check: needs a CUDA device (CPU steps have no graph); --device cpu tries the script",
            file=sys.stderr,
        )
        return 2
    print(
        f"| substeps | graphs captured | max joint_q diff over decisions 1-{EARLY}, graph vs plain / plain vs plain [rad or m] "
        "| final joint_q diff, same pairs | max grip diff over the run, same pairs [kgf] |"
    )
    print("|---|---|---|---|---|")
    rc = 0
    for substeps in (4, 3, 1):
        q1_graph, q_graph, grip_graph, graphs = run(substeps, True, args.worlds, args.decisions, args.device)
        q1_plain, q_plain, grip_plain, _ = run(substeps, False, args.worlds, args.decisions, args.device)
        q1_floor, q_floor, grip_floor, _ = run(substeps, False, args.worlds, args.decisions, args.device)
        first = [float((q - q1_plain).abs().max()) for q in (q1_graph, q1_floor)]  # over the EARLY decisions
        final = [float((q - q_plain).abs().max()) for q in (q_graph, q_floor)]
        most = [float((g - grip_plain).abs().max()) for g in (grip_graph, grip_floor)]
        cells = " | ".join(f"{a:.3g} / {b:.3g}" for a, b in (first, final, most))
        print(f"| {substeps} | {graphs} | {cells} |", flush=True)
        if args.device.startswith("cuda") and graphs == 0:  # the capture fell back: nothing was compared
            print(f"cuda_graph_check: no graph was captured at {substeps} substeps", file=sys.stderr)
            rc = 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
