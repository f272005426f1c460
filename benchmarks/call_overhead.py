"""Per-call host cost of the pieces of an env decision, at a few worlds (where the work itself is
negligible, so what is left is Python, dispatch and launch overhead: on a GPU this is the CPU time
that must stay below the GPU time of a decision).

    python benchmarks/call_overhead.py --worlds 4 --calls 300
"""

from __future__ import annotations

import argparse
import json
import time

import torch
import warp as wp
from benchmarks_common import flexion_action


def per_call_ms(fn, calls: int) -> float:
    for _ in range(5):
        fn()
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t) / calls * 1e3


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worlds", type=int, default=4)
    p.add_argument("--calls", type=int, default=300)
    args = p.parse_args()
    wp.config.quiet = True
    torch.set_num_threads(1)
    from forcegrip_rl.envs import EnvConfig, make_env

    n = args.worlds
    env = make_env(EnvConfig(curriculum="C6", sim={"on_overflow": "warn"}), num_envs=n, device="cpu")
    sim, wrist = env.base_env.sim, env.transform[2]
    action = flexion_action(n, env.device)
    td = env.reset()
    for _ in range(5):
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    one = torch.zeros(n, dtype=torch.bool)
    one[0] = True

    def env_reset_one():
        x = td.clone()
        x["_reset"] = one[:, None]
        env.reset(x, select_reset_only=True)

    r = {
        "worlds": n,
        "output_refresh_ms": per_call_ms(sim._refresh_outputs, args.calls),
        "wrist_motion_ms": per_call_ms(lambda: wrist._inv_call(td), args.calls),
        "sim_reset_one_ms": per_call_ms(lambda: sim.reset(one), args.calls // 3),
        "env_reset_one_ms": per_call_ms(env_reset_one, args.calls // 3),
        "base_observe_ms": per_call_ms(env.base_env._observe, args.calls),
    }
    print(json.dumps(r))


if __name__ == "__main__":
    main()
