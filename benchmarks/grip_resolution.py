"""How far does one decision's target change move the grip? The grip's resolution under the action.

A policy moves each DoF's PD target by at most ``max_delta_deg`` (5 deg) per decision, so the drive
stiffness sets how many kgf one decision's action can add or take away once the fingers touch: the
steps a policy must regulate the grip with, against the force reward's width (about 1 kgf:
``exp(-(error / 1 kgf)^2)``). Here the simulator alone closes every flexion DoF by ``--step`` of the
limit per decision (``--step 0.2`` = 1 deg a decision) on an object held kinematic for the whole run
(``hold_time`` longer than the run: the object cannot move, so the grip is the drives' doing), and the
grip of each world is read every decision. Reported per recipe's physics: the median over worlds of the
grip's rise per decision while it climbs from 1 to 10 kgf, and that per degree of target change.

    python benchmarks/grip_resolution.py --recipes recipes/c1.toml recipes/c1_stiff.toml [--worlds 16]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from benchmarks_common import emit, flexion_action


def grip_rise(grip: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Per world, the mean rise per decision [kgf] of ``grip`` (T, N) over the decisions whose grip lies
    in [low, high); NaN for a world with fewer than two such decisions."""
    inside = (grip[:-1] >= low) & (grip[:-1] < high)
    rise = torch.where(inside, grip[1:] - grip[:-1], torch.zeros_like(grip[1:]))
    count = inside.sum(0)
    return torch.where(
        count >= 2, rise.sum(0) / count.clamp(min=1), torch.full_like(count, float("nan"), dtype=grip.dtype)
    )


def measure(recipe: str | None, worlds: int, decisions: int, step: float, device: str, seed: int) -> dict:
    from forcegrip_rl.envs import EnvConfig, make_sim_config
    from forcegrip_rl.recipes.config import load_config
    from forcegrip_rl.sim import HandSimulator, PhysicsConfig

    physics = load_config(recipe).env.sim if recipe else PhysicsConfig()
    physics = dataclasses.replace(physics, hold_time=2.0 * decisions * physics.decision_dt, on_overflow="warn")
    sim = HandSimulator(make_sim_config(EnvConfig(sim=physics), worlds, device, seed))
    sim.reset()
    action = flexion_action(worlds, sim.torch_device) * (step / 0.5)  # flexion_action closes at 0.5
    grip = []
    t0 = time.perf_counter()
    for _ in range(decisions):
        sim.step(action)
        grip.append(sim.grip_kgf.clone())
    grip = torch.stack(grip).cpu()
    rise = grip_rise(grip, 1.0, 10.0)
    deg = step * physics.max_delta_deg  # flexion target change per decision [deg]
    median = float(rise.nanmedian())
    return {
        "recipe": recipe,
        "drive_ke": physics.hand.drive_ke,
        "drive_kd": physics.hand.drive_kd,
        "impratio": physics.impratio,
        "worlds": worlds,
        "decisions": decisions,
        "target_change_deg_per_decision": deg,
        "worlds_measured": int(rise.isfinite().sum()),
        "median_rise_kgf_per_decision": median,
        "median_rise_kgf_per_deg": median / deg,
        "rise_p25_p75_kgf_per_decision": [float(rise.nanquantile(0.25)), float(rise.nanquantile(0.75))],
        "final_grip_median_kgf": float(grip[-1].median()),
        "seconds": time.perf_counter() - t0,
        "device": device,
        "date": time.strftime("%Y-%m-%d"),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipes", nargs="+", default=["recipes/c1.toml", "recipes/c1_stiff.toml"])
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--decisions", type=int, default=45, help="decisions of closing (30 a second)")
    p.add_argument("--step", type=float, default=0.2, help="flexion action per decision, of max_delta_deg (0..1)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="append one JSON line per recipe to this file")
    args = p.parse_args(argv)
    if not 0.0 < args.step <= 1.0:
        p.error(f"--step must be in (0, 1], got {args.step}")
    for recipe in args.recipes:
        emit(measure(recipe, args.worlds, args.decisions, args.step, args.device, args.seed), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
