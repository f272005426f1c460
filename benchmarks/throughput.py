"""Throughput of the ForceGrip simulator alone and of the full env (all transforms), same N, same run.

Scripted hands close on their objects (flexion DoFs driven at -0.5 of the 5 deg/decision limit),
so contacts are real. Three loops, one JSON line each:

- ``sim``: the simulator alone, all worlds restarted every 90 decisions, wrists held still.
- ``env``: the full env (C6: every transform, sensor and reward; moving wrists; partial resets of the
  worlds whose object left the hand), all worlds restarted every 90 decisions. The simulator's inputs
  (reset masks with the generator state before each reset, actions, wrist trajectories) are recorded.
- ``replay`` (runs after ``env``): a second simulator alone, fed exactly those recorded inputs, so it
  does the same physics as the env did (the env's worlds cost more to simulate than ``sim``'s:
  released, ejected and freshly reset objects). env / replay is the cost of everything the env adds
  on top of the physics.

Every row has the timed decisions' MuJoCo solver iterations (``solver_iters_mean`` over worlds and
``solver_iters_step_max``, the max over worlds that a GPU step pays; ``HandSimulator.pop_solver_stats``).

    python benchmarks/throughput.py --mode sim --worlds 1024 4096 8192 16384 --decisions 300
    python benchmarks/throughput.py --mode all --worlds 8192 --decisions 180
"""

from __future__ import annotations

import argparse
import dataclasses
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


def bench_sim(n: int, decisions: int, device: str, warmup: int, physics=None) -> dict:
    from forcegrip_rl.sim import HandSimulator, PhysicsConfig, SimConfig

    physics = physics or PhysicsConfig()
    fields = {f.name: getattr(physics, f.name) for f in dataclasses.fields(PhysicsConfig)}
    mem0 = free_mem(device)
    t0 = time.perf_counter()
    sim = HandSimulator(SimConfig(**{**fields, "on_overflow": "warn"}, num_worlds=n, device=device))
    action = flexion_action(n, sim.torch_device)
    for _ in range(warmup):
        sim.step(action)
    sync(device)
    t_setup = time.perf_counter() - t0
    sim.pop_solver_stats()  # the timed decisions' solver iterations only
    t0 = time.perf_counter()
    for i in range(decisions):
        if i % 90 == 0:
            sim.reset()
        sim.step(action)
    sync(device)
    dt = time.perf_counter() - t0
    overflow = sim.check_overflow() + sim.overflow_count
    return {
        "mode": "sim",
        "worlds": n,
        "decisions": decisions,
        "seconds": dt,
        "setup_s": t_setup,
        "agent_steps_per_s": n * decisions / dt,
        "physics_steps_per_s": n * decisions * sim.cfg.substeps / dt,
        "max_contacts_per_world": sim.max_contacts_seen / n,
        "overflow_worlds": overflow,
        "mean_grip_kgf": float(sim.grip_kgf.mean()),
        "gpu_mem_gib": mem0 - free_mem(device),
        **sim.pop_solver_stats(),
    }


class SimInputRecorder:
    """From construction on, wraps a simulator's ``reset`` and ``step`` to record their inputs
    (device copies; the generator state before each reset, so a replay draws the same episodes)."""

    def __init__(self, sim):
        self.sim, self.calls = sim, []
        self._reset, self._step = sim.reset, sim.step
        sim.reset, sim.step = self.reset, self.step

    def reset(self, mask=None):
        self.calls.append(("reset", None if mask is None else mask.clone(), self.sim.generator.get_state()))
        self._reset(mask)

    def step(self, action):
        self.calls.append(("step", action.clone(), {k: v.clone() for k, v in self.sim.wrist_traj.items()}))
        self._step(action)


def bench_env(n: int, decisions: int, device: str, warmup: int, recording: dict | None = None, physics=None) -> dict:
    """The full env loop; if ``recording`` is a dict, the simulator's inputs go into it (for ``bench_replay``)."""
    from forcegrip_rl.envs import EnvConfig, make_env
    from forcegrip_rl.sim import PhysicsConfig

    physics = dataclasses.replace(physics or PhysicsConfig(), on_overflow="warn")
    mem0 = free_mem(device)
    t0 = time.perf_counter()
    env = make_env(EnvConfig(curriculum="C6", sim=physics), num_envs=n, device=device)
    action = flexion_action(n, env.device)
    td = env.reset()
    for _ in range(warmup):
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    sync(device)
    t_setup = time.perf_counter() - t0
    recorder = SimInputRecorder(env.base_env.sim) if recording is not None else None
    env.base_env.sim.pop_solver_stats()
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
    if recorder is not None:
        sim = env.base_env.sim
        recording.update(cfg=sim.cfg, calls=recorder.calls, final_dof_pos=sim.dof_pos.clone())
    return {
        "mode": "env",
        "worlds": n,
        "decisions": decisions,
        "seconds": dt,
        "setup_s": t_setup,
        "agent_steps_per_s": n * decisions / dt,
        "physics_steps_per_s": n * decisions * physics.substeps / dt,
        "mean_reward": float(out["next", "reward"].mean()),
        "gpu_mem_gib": mem0 - free_mem(device),
        "episode_ends_per_decision": float(finished) / decisions,
        **env.base_env.sim.pop_solver_stats(),
    }


def bench_replay(n: int, decisions: int, device: str, warmup: int, recording: dict) -> dict:
    """A fresh simulator alone, fed the inputs ``bench_env`` recorded."""
    from forcegrip_rl.sim import HandSimulator

    cfg, calls = recording["cfg"], recording.pop("calls")
    mem0 = free_mem(device)
    t0 = time.perf_counter()
    sim = HandSimulator(cfg)
    first_action = next(x for kind, x, _ in calls if kind == "step")
    for _ in range(warmup):
        sim.step(first_action)
    sync(device)
    t_setup = time.perf_counter() - t0
    steps = 0
    sim.pop_solver_stats()
    t0 = time.perf_counter()
    for kind, x, extra in calls:
        if kind == "reset":
            sim.generator.set_state(extra)
            sim.reset(x)
        else:
            for k, v in extra.items():
                sim.wrist_traj[k].copy_(v)
            sim.step(x)
            steps += 1
    sync(device)
    dt = time.perf_counter() - t0
    assert steps == decisions, (steps, decisions)
    return {
        "mode": "replay",
        "worlds": n,
        "decisions": decisions,
        "seconds": dt,
        "setup_s": t_setup,
        "agent_steps_per_s": n * decisions / dt,
        "physics_steps_per_s": n * decisions * cfg.substeps / dt,
        "max_contacts_per_world": sim.max_contacts_seen / n,
        "mean_grip_kgf": float(sim.grip_kgf.mean()),
        "gpu_mem_gib": mem0 - free_mem(device),
        # how closely the replay reproduced the env's physics (0 on the CPU; GPU atomics may reorder)
        "final_dof_pos_max_diff_rad": float((sim.dof_pos - recording["final_dof_pos"]).abs().max()),
        **sim.pop_solver_stats(),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--mode",
        choices=["sim", "env", "both", "all"],
        default="sim",
        help="both = sim + env; all = sim + env + replay (the env's physics, simulator alone)",
    )
    p.add_argument("--worlds", type=int, nargs="+", default=[4])
    p.add_argument("--decisions", type=int, default=180)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", default=None, help="append JSON lines here")
    p.add_argument(
        "--recipe", default=None, help="take the physics (env.sim) from this recipe, e.g. recipes/c1_480hz.toml"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="recipe override of the physics, as the PPO recipe's (e.g. env.sim.hand.wrist_mass=0)",
    )
    args = p.parse_args()
    physics = None
    if args.recipe or args.set:
        from forcegrip_rl.recipes.config import load_config

        physics = load_config(args.recipe, args.set).env.sim
    wp.config.quiet = True
    card = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "cpu"
    modes = {"both": ["sim", "env"], "all": ["sim", "env", "replay"]}.get(args.mode, [args.mode])
    for n in args.worlds:
        for mode in modes:
            if mode == "sim":
                r = bench_sim(n, args.decisions, args.device, args.warmup, physics)
            elif mode == "env":
                recording = {} if "replay" in modes else None
                r = bench_env(n, args.decisions, args.device, args.warmup, recording, physics)
            else:
                r = bench_replay(n, args.decisions, args.device, args.warmup, recording)
            r.update(card=card, date=time.strftime("%Y-%m-%d"), recipe=args.recipe, overrides=args.set)
            line = json.dumps(r)
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(line + "\n")
            torch.cuda.empty_cache() if args.device.startswith("cuda") else None


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
