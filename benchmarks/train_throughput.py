"""Throughput of the whole PPO training loop (the real recipe's collect + GAE + update) and its split.

For each N: a few epochs of ``forcegrip_rl.recipes.ppo``'s own ``collect``, normalizer update,
``GAE`` and ``update`` (curriculum C1 phase 1 unless ``--curriculum``; full 3023-value observation),
then, in the same process, the pieces alone:
- ``env``: ``env.step_and_maybe_reset`` with the policy's actions replaced by stored random ones
  (physics, sensors, transforms, rewards, resets);
- ``inference``: policy + next-state value on a fixed observation (what collect adds: the critic
  runs once per observation, plus on the few envs reset in between, left out here);
- ``gae``, ``update``: on the last collected batch.
Every timing synchronizes the device before and after; GPU memory peak from torch's allocator;
the timed epochs' MuJoCo solver iterations (mean over worlds, and the per-step max over worlds that
a GPU step pays; ``HandSimulator.pop_solver_stats``). ``--recipe`` takes the physics from a recipe.
Levers (off by default, each a flag) let a change be measured against the baseline in one call.

    python benchmarks/train_throughput.py --worlds 4096 8192 --epochs 3 [--tf32] [--fused-adam] [--bf16] [--compile]
        [--model gvs_channels=(8,16)] [--profile 25]

``--init CHECKPOINT`` starts from a trained agent in its own env (its physics, curriculum and phase), so
that collection pays for a learned grasp's solver work (a fresh agent's grasp is light: in a training run
collection slowed 1.3x as the policy learned to hold, RESULTS.md; ``env_only`` still replays random
actions, so under ``--init`` only ``collect`` pays for the learned grasp). ``--sim KEY=VALUE`` overrides
the physics (``env.sim``, nested keys dotted: ``hand.drive_ke=10``). ``--synthetic`` times normalizer, GAE and update alone on synthetic rollouts of the same keys and
shapes (no env: nothing to compile, seconds on a fresh GPU machine). ``--model KEY=VALUE`` changes the network (a ModelConfig field, Python literal), e.g. a cheaper global
voxel encoder; ``--profile K`` adds the K operators with the most device time in one more update
(torch.profiler), so that the update's milliseconds can be attributed.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import time

import torch
from benchmarks_common import emit, sync


def timed(device, fn, *args):
    """(seconds, result) of ``fn(*args)``, the device synchronized before and after."""
    sync(device)
    t0 = time.perf_counter()
    result = fn(*args)
    sync(device)
    return time.perf_counter() - t0, result


def bench(n: int, args) -> dict:
    from forcegrip_rl.envs import EnvConfig, make_env
    from forcegrip_rl.models import make_agent
    from forcegrip_rl.recipes.config import ModelConfig, PPOConfig, load_config
    from forcegrip_rl.recipes.ppo import collect, make_loss, make_optimizer, normalize_values, update
    from forcegrip_rl.sim import PhysicsConfig

    device = torch.device(args.device)
    if args.tf32:
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    ckpt = None
    if args.init:  # a trained agent, in its own env: its physics, curriculum and phase (a learned grasp's load)
        from forcegrip_rl.recipes.trained import checkpoint_env, load_agent
        from forcegrip_rl.runs import CheckpointError, load_checkpoint

        try:
            ckpt = load_checkpoint(args.init)
        except (CheckpointError, OSError) as e:
            raise SystemExit(f"train_throughput: --init: {e}") from None
        ckpt_cfg, agent = load_agent(ckpt, device)
        agent.train()
    else:
        agent = make_agent(ModelConfig(**args.model), device)
    ppo = PPOConfig(
        rollout_steps=args.rollout,
        update_epochs=args.update_epochs,
        num_minibatches=args.minibatches,
    )
    loss_module, gae = make_loss(agent, ppo)
    optimizer = make_optimizer(loss_module, dataclasses.replace(ppo, fused_adam=args.fused_adam))
    if args.bf16:  # autocast the loss's forward passes (the backward follows the forward's dtypes)
        forward = loss_module.forward

        def autocast_forward(td):
            with torch.autocast(device.type, dtype=torch.bfloat16):
                return forward(td)

        loss_module.forward = autocast_forward
    if args.compile:  # torch.compile of the loss's forward (networks, distributions; the backward through AOTAutograd)
        loss_module.forward = torch.compile(loss_module.forward, dynamic=False)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    if args.synthetic:
        return bench_update_alone(n, args, agent, loss_module, optimizer, gae, ppo)
    if ckpt is not None:
        env = checkpoint_env(ckpt_cfg, ckpt, n, device, 0, {"sim": args.sim})
    else:  # --sim through the config loader, as --init's: checked keys and values, nested groups (hand.drive_ke)
        from forcegrip_rl.recipes.trained import env_config

        physics = load_config(args.recipe).env.sim if args.recipe else PhysicsConfig()
        env = make_env(env_config(EnvConfig(curriculum=args.curriculum, sim=physics), {"sim": args.sim}), n, device, 0)
        env.curriculum.advance(0)
    td = env.reset()
    epochs = []
    batch = None
    for e in range(args.epochs + 1):  # the first epoch warms up (compile, graph capture)
        if e == 1:
            env.base_env.sim.pop_solver_stats()  # the timed epochs' solver statistics only
        parts = {}
        parts["collect"], (batch, td) = timed(device, collect, env, agent, td, args.rollout)
        parts["normalizer"], _ = timed(device, agent.normalizer.update, batch)
        with torch.no_grad():  # GAE with the recipe's value normalization around it
            parts["gae"], _ = timed(device, normalize_values, agent, batch, gae)
        parts["update"], _ = timed(device, update, loss_module, optimizer, batch, ppo)
        if e > 0:
            epochs.append(parts)
    mean = {k: sum(p[k] for p in epochs) / len(epochs) for k in epochs[0]}
    solver = env.base_env.sim.pop_solver_stats()
    epoch_s = sum(mean.values())
    steps = n * args.rollout

    # the pieces alone
    actions = torch.rand(args.rollout, n, 23, device=device) * 2 - 1

    def env_only(td):
        for t in range(args.rollout):
            td["action"] = actions[t]
            _, td = env.step_and_maybe_reset(td)
        return td

    t_env, td = timed(device, env_only, td)
    obs = td.clone()

    @torch.no_grad()
    def inference_only():
        for _ in range(args.rollout):
            agent.policy(obs)
            agent.value(obs)

    t_inf, _ = timed(device, inference_only)
    row = {
        **row_header("train", n, args, agent),
        "agent_steps_per_s": steps / epoch_s,
        "epoch_s": epoch_s,
        "split_s": mean,
        "env_only_s": t_env,
        "inference_only_s": t_inf,
        "env_only_agent_steps_per_s": steps / t_env,
        **solver,
        "gpu_mem_peak_gib": torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else float("nan"),
    }
    if args.profile:
        row["profile_update"] = profile_update(device, lambda: update(loss_module, optimizer, batch, ppo), args.profile)
    return row


def row_header(mode: str, n: int, args, agent) -> dict:
    """What a result row says of its run: mode, N, card, batch geometry, levers, parameter count."""
    device = torch.device(args.device)
    return {
        "mode": mode,
        "worlds": n,
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "rollout": args.rollout,
        "update_epochs": args.update_epochs,
        "minibatches": args.minibatches,
        "recipe": args.recipe,
        "init": args.init,
        "sim": args.sim,
        "levers": {
            "tf32": args.tf32,
            "fused_adam": args.fused_adam,
            "bf16": args.bf16,
            "compile": args.compile,
            "model": args.model,
        },
        "parameters": sum(p.numel() for p in agent.parameters()),
    }


def synthetic_rollout(agent, n: int, steps: int, device):
    """An (n, steps) batch with the keys and shapes :func:`forcegrip_rl.recipes.ppo.collect` stores,
    without physics: uniform observations, the agent's own sampled actions, log-probabilities and
    values, unit-normal rewards and 1 % of decisions ending an episode."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from forcegrip_rl.layout import GROUP_SIZES

    shape = (n, steps)
    obs = {name: torch.rand(*shape, size, device=device) for name, size in GROUP_SIZES.items()}
    obs["gvs"] = (torch.rand(*shape, 9, 5, 10, device=device) < 0.1).float()  # occupancies
    obs["lvs"] = (torch.rand(*shape, 2160, device=device) < 0.1).float()
    td = TensorDict({"obs": obs}, batch_size=shape, device=device)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # one decision at a time, as collect()
        td = torch.stack([agent.critic(agent.policy(td[:, t])) for t in range(steps)], dim=1)
    done = torch.rand(*shape, 1, device=device) < 0.01
    td["next"] = TensorDict(
        {
            "reward": torch.randn(*shape, 1, device=device),
            "done": done,
            "terminated": done,
            "truncated": torch.zeros_like(done),
            "state_value": td["state_value"].roll(-1, dims=1),
        },
        batch_size=shape,
    )
    return td.exclude("loc", "scale")


def bench_update_alone(n: int, args, agent, loss_module, optimizer, gae, ppo) -> dict:
    """``--synthetic``: normalizer, GAE and update on :func:`synthetic_rollout` batches (no env, so
    no physics to compile): the update's share of an epoch, its levers and its profile."""
    from forcegrip_rl.recipes.ppo import normalize_values, update

    device = torch.device(args.device)
    epochs, peak = [], 0.0
    for e in range(args.epochs + 1):
        batch = synthetic_rollout(agent, n, args.rollout, device)
        if device.type == "cuda":  # the peak of the update's epoch, not of making the batch
            torch.cuda.reset_peak_memory_stats(device)
        parts = {}
        parts["normalizer"], _ = timed(device, agent.normalizer.update, batch)
        with torch.no_grad():
            parts["gae"], _ = timed(device, normalize_values, agent, batch, gae)
        parts["update"], _ = timed(device, update, loss_module, optimizer, batch, ppo)
        if device.type == "cuda":
            peak = max(peak, torch.cuda.max_memory_allocated(device) / 2**30)
        if e > 0:
            epochs.append(parts)
    mean = {k: sum(p[k] for p in epochs) / len(epochs) for k in epochs[0]}
    row = {
        **row_header("update_alone", n, args, agent),
        "split_s": mean,
        "update_samples_per_s": n * args.rollout * args.update_epochs / mean["update"],
        "gpu_mem_peak_gib": peak if device.type == "cuda" else float("nan"),
    }
    if args.profile:
        row["profile_update"] = profile_update(device, lambda: update(loss_module, optimizer, batch, ppo), args.profile)
    return row


def profile_update(device, fn, top: int) -> list[dict]:
    """The ``top`` operators of one call of ``fn`` by self device time (CPU time on a CPU run, as
    ``clock`` says): name, calls, self ms on that clock, self CPU ms. On CUDA the list holds both
    operators and the kernels they launch, so the same time can appear twice (an ``aten::`` row and
    its kernel's row): read it as a ranking, not a sum."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    sync(device)
    with profile(activities=activities) as prof:
        fn()
        sync(device)
    dev_attr = "self_device_time_total" if device.type == "cuda" else "self_cpu_time_total"
    events = sorted(prof.key_averages(), key=lambda e: getattr(e, dev_attr, 0.0), reverse=True)
    return [
        {
            "op": e.key[:80],
            "calls": e.count,
            "clock": "device" if device.type == "cuda" else "cpu",
            "self_ms": round(getattr(e, dev_attr, 0.0) / 1e3, 2),
            "self_cpu_ms": round(e.self_cpu_time_total / 1e3, 2),
        }
        for e in events[:top]
    ]


def literal_overrides(items: list[str], flag: str = "--model") -> dict:
    """``KEY=VALUE`` strings (VALUE a Python literal) as keyword arguments (of ModelConfig for
    ``--model``, of PhysicsConfig for ``--sim``)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"train_throughput: {flag} wants KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):  # a bare word, e.g. activation=relu
            out[key] = value
    return out


def nested(flat: dict) -> dict:
    """``{"hand.drive_ke": 10}`` as ``{"hand": {"drive_ke": 10}}`` (the config loader's nested tables)."""
    out: dict = {}
    for key, value in flat.items():
        *groups, leaf = key.split(".")
        table = out
        for g in groups:
            table = table.setdefault(g, {})
        table[leaf] = value
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, nargs="+", default=[4])
    p.add_argument("--epochs", type=int, default=3, help="timed epochs (after one warm-up epoch)")
    p.add_argument("--rollout", type=int, default=32, help="decisions per env per epoch")
    p.add_argument("--update-epochs", type=int, default=5)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--curriculum", default="C1")
    p.add_argument(
        "--recipe", default=None, help="take the physics (env.sim) from this recipe, e.g. recipes/c1_stiff.toml"
    )
    p.add_argument("--tf32", action="store_true", help="TF32 matmuls and convolutions")
    p.add_argument("--fused-adam", action="store_true", help="torch's fused Adam")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast of the loss's forward passes")
    p.add_argument("--compile", action="store_true", help="torch.compile of the loss's forward passes")
    p.add_argument("--model", action="append", default=[], metavar="KEY=VALUE", help="ModelConfig override")
    p.add_argument(
        "--sim",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="PhysicsConfig override, e.g. solver_iterations=14",
    )
    p.add_argument("--profile", type=int, default=0, metavar="K", help="also profile one update: top K ops")
    p.add_argument(
        "--synthetic", action="store_true", help="the update alone on synthetic rollouts (no env, no physics compile)"
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="CHECKPOINT",
        help="start from a trained agent in its own env (physics, curriculum, phase): the loop under a learned grasp",
    )
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", default=None, help="append JSON lines here")
    args = p.parse_args(argv)
    if args.init and (args.model or args.recipe or args.synthetic):
        p.error(
            "--init takes the network and the physics from the checkpoint: leave out --model, --recipe and --synthetic"
        )
    args.model = literal_overrides(args.model)
    args.sim = nested(literal_overrides(args.sim, "--sim"))
    from forcegrip_rl.recipes.config import ConfigError

    for n in args.worlds:
        try:
            row = bench(n, args)
        except ConfigError as e:  # a bad --sim key or value on the checkpoint's config
            raise SystemExit(f"train_throughput: {e}") from None
        emit(row, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
