"""Throughput of the ForceGrip simulator alone and of the full env (all transforms), same N, same run.

Scripted hands close on their objects (flexion DoFs driven at -0.5 of the 5 deg/decision limit),
episodes restart every 90 decisions (all worlds at once), so contacts are real. Prints one JSON line
per configuration and, with --markdown, a table row for benchmarks/RESULTS.md.

    python benchmarks/throughput.py --mode sim --worlds 1024 4096 8192 16384 --decisions 300
    python benchmarks/throughput.py --mode env --worlds 8192 --decisions 300
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import warp as wp

from benchmarks_common import flexion_action, sync


def free_mem(device) -> float:
    if torch.device(device).type != "cuda":
        return float("nan")
    return torch.cuda.mem_get_info()[0] / 2**30


def bench_sim(n: int, decisions: int, device: str, warmup: int) -> dict:
    from forcegrip_rl.sim import HandSimulator, SimConfig

    mem0 = free_mem(device)
    t0 = time.perf_counter()
    sim = HandSimulator(SimConfig(num_worlds=n, device=device, on_overflow="warn"))
    action = flexion_action(n, sim.torch_device)
    for _ in range(warmup):
        sim.step(action)
    sync(device)
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(decisions):
        if i % 90 == 0:
            sim.reset()
        sim.step(action)
    sync(device)
    dt = time.perf_counter() - t0
    overflow = sim.check_overflow() + sim.overflow_count
    return dict(
        mode="sim",
        worlds=n,
        decisions=decisions,
        seconds=dt,
        setup_s=t_setup,
        agent_steps_per_s=n * decisions / dt,
        physics_steps_per_s=n * decisions * sim.cfg.substeps / dt,
        max_contacts_per_world=sim.max_contacts_seen / n,
        overflow_worlds=overflow,
        mean_grip_kgf=float(sim.grip_kgf.mean()),
        gpu_mem_gib=mem0 - free_mem(device),
    )


def bench_env(n: int, decisions: int, device: str, warmup: int) -> dict:
    from forcegrip_rl.envs import EnvConfig, make_env

    mem0 = free_mem(device)
    t0 = time.perf_counter()
    env = make_env(EnvConfig(curriculum="C6", sim={"on_overflow": "warn"}), num_envs=n, device=device)
    action = flexion_action(n, env.device)
    td = env.reset()
    for _ in range(warmup):
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    sync(device)
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    finished = torch.zeros((), device=env.device)
    for i in range(decisions):
        if i % 90 == 0:
            td = env.reset()
        td["action"] = action
        out, td = env.step_and_maybe_reset(td)
        finished += out["next", "done"].sum()
    sync(device)
    dt = time.perf_counter() - t0
    return dict(
        mode="env",
        worlds=n,
        decisions=decisions,
        seconds=dt,
        setup_s=t_setup,
        agent_steps_per_s=n * decisions / dt,
        physics_steps_per_s=n * decisions * 4 / dt,
        mean_reward=float(out["next", "reward"].mean()),
        gpu_mem_gib=mem0 - free_mem(device),
        episode_ends_per_decision=float(finished) / decisions,
    )


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=["sim", "env", "both"], default="sim")
    p.add_argument("--worlds", type=int, nargs="+", default=[4])
    p.add_argument("--decisions", type=int, default=180)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", default=None, help="append JSON lines here")
    args = p.parse_args()
    wp.config.quiet = True
    card = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
    modes = ["sim", "env"] if args.mode == "both" else [args.mode]
    for n in args.worlds:
        for mode in modes:
            r = (bench_sim if mode == "sim" else bench_env)(n, args.decisions, args.device, args.warmup)
            r.update(card=card, date=time.strftime("%Y-%m-%d"))
            line = json.dumps(r)
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(line + "\n")
            torch.cuda.empty_cache() if args.device.startswith("cuda") else None


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
