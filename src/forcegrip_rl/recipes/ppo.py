"""PPO training of the ForceGrip grip-force policy.

    python -m forcegrip_rl.recipes.ppo recipes/c1.toml --set ppo.lr=1e-4
    python -m forcegrip_rl.recipes.ppo --resume runs/c1

One epoch, top to bottom (:func:`train`):

1. ``env.curriculum.advance(epoch)`` (the env switches phases by its schedule);
2. every ``run.reset_every`` epochs (and on the first epoch of a process) reset all envs;
3. :func:`collect`: ``ppo.rollout_steps`` decisions of all ``env.num_envs`` envs, storing the
   normalized observations the policy saw, its log-probabilities and the critic's values of both
   the observation and the next observation (pre-reset, so time-limit ends bootstrap);
4. fold the rollout's raw observations into the running normalizer;
5. GAE advantages (truncation bootstraps, termination does not), with ``ppo.normalize_value`` on
   de-normalized values and targets re-normalized by the return statistics (:func:`normalize_values`);
6. :func:`update`: ``ppo.update_epochs`` passes of ``ppo.num_minibatches`` minibatches through
   :func:`gradient_step`, the only place that touches gradients (a DDP/torchrun port averages
   gradients there and gives each rank its own seed and env slice); the adaptive learning rate
   follows each step's KL (:func:`adapt_lr`);
7. learning-rate schedule step (not for "adaptive"), CSV + wandb log, the non-finite guard (a NaN
   or infinite loss, gradient norm, parameter or normalizer statistic stops the run before it is
   checkpointed), checkpoint; at the end of P1 the P1 gate (:func:`p1_gate`).

The run directory is the run (``forcegrip_rl.runs``): a training holds its lock, and a resume
continues in the directory it is given (a copy is a fork) after checking, before writing anything,
that the checkpoint and the config fit (network, curriculum, seed, world size). SIGINT and SIGTERM
stop at the end of the current epoch with a checkpoint; a second one stops at once.

Checkpoints hold no simulator state. Envs are therefore reset every ``run.reset_every`` epochs
(rarely: a reset restarts every episode in flight), in interrupted and uninterrupted runs alike, and
resuming from a checkpoint at such an epoch continues bit-exactly on CPU. A checkpoint at any other
epoch (a periodic one between resets, a graceful stop's, or the last one of a run cut with
``--stop-at`` or ``--max-minutes``) resumes from a fresh reset of every env: parameters, optimizer, normalizer, curriculum and every RNG stream continue exactly, the
episodes in flight restart, so the continued run is a valid but not bit-identical continuation.
Exactness rests on ``env.get_rng_state()`` / ``env.set_rng_state(state)`` (the one generator the
simulator and every transform draw from) and a reset that rebuilds every simulator state from it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import random
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _interrupted_while_starting(signum, frame):
    print("interrupted while starting: nothing written", file=sys.stderr)
    sys.exit(128 + signum)


if __name__ == "__main__":  # a Ctrl-C while the imports below load (seconds): one line, not a traceback
    signal.signal(signal.SIGINT, _interrupted_while_starting)

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

from forcegrip_rl.envs import ForceGripTransformedEnv, make_env
from forcegrip_rl.eval.metrics import episode_success_ratio
from forcegrip_rl.layout import group_sizes
from forcegrip_rl.models import ForceGripAgent, format_parameter_counts, make_agent, parameter_counts
from forcegrip_rl.recipes import distributed
from forcegrip_rl.recipes.cli import add_verbose, float_at_least, int_at_least
from forcegrip_rl.recipes.config import (
    DEVICE_DEFAULTS,
    ConfigError,
    PPOConfig,
    RecipeConfig,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    dump_toml,
    load_config,
    resolve_device,
    resolve_device_defaults,
    resume_conflicts,
)
from forcegrip_rl.runs import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CSVLog,
    GracefulStop,
    NonFiniteError,
    ResumePoint,
    RunDirectory,
    RunError,
    StopNow,
    aside_path,
    atomic_write,
    check_finite,
    init_wandb,
    notice,
    preserved_rng,
    quiet_warp,
    resume_point,
    rng_state,
    same_path,
    save_checkpoint,
    set_rng_state,
    utc_stamp,
)
from forcegrip_rl.runs.checkpoints import checkpoint_path

__all__ = [
    "adapt_lr",
    "collect",
    "gradient_step",
    "main",
    "make_loss",
    "make_optimizer",
    "normalize_values",
    "stagger_episodes",
    "train",
    "update",
]

ROLLOUT_KEYS = (
    "obs",
    "obs_norm",
    "action",
    "action_log_prob",
    "state_value",
    *(
        ("next", k)
        for k in ("reward", "done", "terminated", "truncated", "stats", "state_value", "episode_reward", "step_count")
    ),
)
"""What :func:`collect` stores per decision: policy inputs and outputs, values, and the
transition's outcome, with the episode's return and length so far (the env's ``RewardSum`` and
``StepCounter``; the next observation is dropped once its value is computed)."""

CPU_COST_NOTE_FACTOR = 10
"""A CPU run asking for more than this many times the agent steps of the CPU default run
(``DEVICE_DEFAULTS["cpu"]``) says so before it starts."""


# ------------------------------------------------------------------------------------ losses
def make_loss(agent: ForceGripAgent, ppo: PPOConfig) -> tuple[ClipPPOLoss, GAE]:
    """Clipped PPO loss over the agent's actor and critic, and GAE over stored values."""
    loss = ClipPPOLoss(
        agent.actor,
        agent.critic,
        clip_epsilon=ppo.clip_epsilon,
        entropy_coeff=ppo.entropy_coeff,
        critic_coeff=ppo.critic_coeff,
        loss_critic_type=ppo.loss_critic_type,
        normalize_advantage=ppo.normalize_advantage,
        clip_value=ppo.clip_value or None,
    )
    # value_network=None: GAE reads "state_value" / ("next", "state_value") written by collect().
    gae = GAE(gamma=ppo.gamma, lmbda=ppo.gae_lambda, value_network=None, average_gae=False)
    return loss, gae


def make_lr_scheduler(
    optimizer: torch.optim.Optimizer, ppo: PPOConfig, epochs: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """Per-epoch learning-rate factor: constant 1, linear 1 -> 0, or cosine 1 -> 0 over ``epochs``
    ("adaptive": constant 1 here; :func:`update` moves the rate, and the trainer never steps this)."""
    shapes = {
        "constant": lambda e: 1.0,
        "adaptive": lambda e: 1.0,
        "linear": lambda e: max(0.0, 1.0 - e / epochs),
        "cosine": lambda e: 0.5 * (1.0 + math.cos(math.pi * min(e, epochs) / epochs)),
    }
    return torch.optim.lr_scheduler.LambdaLR(optimizer, shapes[ppo.lr_schedule])


# ------------------------------------------------------------------------------------ rollout
@torch.no_grad()
def collect(
    env: ForceGripTransformedEnv, agent: ForceGripAgent, td: TensorDictBase, steps: int
) -> tuple[TensorDictBase, TensorDictBase]:
    """Run ``steps`` decisions from ``td`` (auto-resetting finished envs).

    The critic runs once per observation: the value of a decision's next observation is also the
    value of the following decision's observation, except in the envs that were reset in between,
    whose new observations alone go through the critic (observation statistics change only after
    collection, so both are the same function).

    Returns the (N, steps) batch of ``ROLLOUT_KEYS`` and the observation to continue from.
    """
    batch = None  # (N, steps), allocated at the first decision and filled in place
    next_value = reset = None  # the last next observation's value and the envs reset after it
    with set_exploration_type(ExplorationType.RANDOM):  # the actor's default is the deterministic action
        for t in range(steps):
            agent.policy(td)  # also writes the normalized observation the critic reads
            if next_value is None:
                agent.critic(td)
            else:
                value = next_value.clone()
                rows = reset.nonzero().squeeze(-1)
                if rows.numel():
                    value[rows] = agent.critic(td.select(*agent.critic.in_keys)[rows])["state_value"]
                td.set("state_value", value)
            td, carry = env.step_and_maybe_reset(td)
            agent.value(td["next"])
            next_value, reset = td["next", "state_value"], td["next", "done"].reshape(-1)
            frame = td.select(*ROLLOUT_KEYS)
            if batch is None:
                batch = frame.unsqueeze(1).expand(*frame.batch_size, steps).clone()
            else:
                batch[:, t] = frame
            td = carry
    return batch, td


def stagger_episodes(td: TensorDictBase, episode_length: int, seed: int) -> None:
    """Set every env's ``"step_count"`` in ``td`` (just after a reset of every env) to a random decision in
    [0, ``episode_length``), drawn from ``seed`` alone: each env's first episode then ends by the time
    limit after a random share of its length (``run.stagger_episodes``)."""
    count = td.get("step_count")
    gen = torch.Generator(device=count.device).manual_seed(seed)
    offsets = torch.randint(0, episode_length, count.shape, generator=gen, device=count.device)
    td.set("step_count", offsets.to(count.dtype))


# ------------------------------------------------------------------------------------ update
def gradient_step(
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    minibatch: TensorDictBase,
    max_grad_norm: float,
    ddp: distributed.Distributed | None = None,
) -> dict[str, torch.Tensor]:
    """One optimizer step on one minibatch; the only place gradients are computed and applied.
    The actor's and the critic's gradients are clipped to ``max_grad_norm`` separately."""
    out = loss_module(minibatch)
    loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if ddp is not None:  # torchrun: average over ranks before clipping, so every rank steps alike
        ddp.average_gradients(loss_module.parameters())
    norms = {
        f"grad_norm_{role}": torch.nn.utils.clip_grad_norm_(
            list(getattr(loss_module, f"{role}_network_params").values(True, True)), max_grad_norm
        )
        for role in ("actor", "critic")
    }
    optimizer.step()
    logs = {
        k: out[k].detach()
        for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx")
    }
    logs["explained_variance"] = out["explained_variance"].detach().mean()
    logs |= {k: v.detach() for k, v in norms.items()}
    return logs


def make_optimizer(loss_module: ClipPPOLoss, ppo: PPOConfig) -> torch.optim.Adam:
    """Adam over the loss module's parameters with ``ppo``'s rate, epsilon and implementation."""
    return torch.optim.Adam(loss_module.parameters(), lr=ppo.lr, eps=ppo.adam_eps, fused=ppo.fused_adam or None)


def with_adam_implementation(state: dict, fused: bool) -> dict:
    """Adam's saved ``state`` with its param groups set to the implementation ``fused`` asks for
    (``load_state_dict`` keeps the saved groups' flags over the new optimizer's and places the
    step counters by them), the moments untouched."""
    groups = [{**g, "fused": fused or None, "foreach": None} for g in state["param_groups"]]
    return {**state, "param_groups": groups}


def adapt_lr(optimizer: torch.optim.Optimizer, kl: float, ppo: PPOConfig) -> float:
    """The adaptive rule of ``ppo.lr_schedule = "adaptive"`` after one gradient step of KL ``kl``:
    divide the rate by 1.5 above 2 x ``desired_kl``, multiply by 1.5 below half of it, keep it in
    [``lr_min``, ``lr_max``]. Returns the new rate."""
    lr = optimizer.param_groups[0]["lr"]
    if kl > 2.0 * ppo.desired_kl:
        lr = lr / 1.5
    elif kl < 0.5 * ppo.desired_kl:
        lr = lr * 1.5
    lr = min(max(lr, ppo.lr_min), ppo.lr_max)
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr


def update(
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    ppo: PPOConfig,
    ddp: distributed.Distributed | None = None,
) -> dict[str, float]:
    """``ppo.update_epochs`` shuffled passes of ``ppo.num_minibatches`` gradient steps; mean logs,
    ``"lr"`` the mean rate the steps took. With the adaptive schedule the rate follows each step's KL
    (averaged over torchrun ranks), so it moves within the update: the KL is measured from the rollout's
    policy, growing over the steps, and the rate is typically cut in the update's last steps."""
    flat = batch.reshape(-1)
    size = flat.shape[0] // ppo.num_minibatches
    logs: list[dict[str, torch.Tensor]] = []
    for _ in range(ppo.update_epochs):
        for idx in torch.randperm(flat.shape[0], device=flat.device).split(size):
            rate = optimizer.param_groups[0]["lr"]
            logs.append(gradient_step(loss_module, optimizer, flat[idx], ppo.max_grad_norm, ddp))
            logs[-1]["lr"] = torch.tensor(rate, dtype=torch.float64)
            if ppo.lr_schedule == "adaptive":
                kl = logs[-1]["kl_approx"].reshape(1).float()
                if ddp is not None:
                    kl = ddp.sum(kl) / ddp.world_size
                adapt_lr(optimizer, float(kl), ppo)
    return {k: torch.stack([log[k] for log in logs]).mean().item() for k in logs[0]}


def normalize_values(agent, batch: TensorDictBase, gae: GAE, ddp: distributed.Distributed | None = None) -> None:
    """GAE on a rollout whose ``"state_value"`` entries are the critic's normalized outputs: they are
    de-normalized for GAE, the return statistics take in the value targets, and ``"value_target"``
    and ``"state_value"`` are then re-normalized with the new statistics for the loss (in place)."""
    vn = agent.value_normalizer
    for key in ("state_value", ("next", "state_value")):
        batch.set(key, vn.denormalize(batch.get(key)))
    gae(batch)
    vn.update(batch.get("value_target"), reduce=ddp.sum if ddp is not None else None)
    for key in ("state_value", "value_target"):
        batch.set(key, vn.normalize(batch.get(key)))


# ------------------------------------------------------------------------------------ P1 gate
P1_GATE_R = 0.8
"""Can-squeeze Pearson r below which a policy at the end of P1 is not expected to follow the trigger later."""


def p1_gate_epoch(curriculum) -> int | None:
    """The epoch count at which the curriculum's P1 stage (alone, not merged) ends, or None."""
    if curriculum.stages[0] != "P1" or len(curriculum.stage_starts) < 2:
        return None
    return curriculum.stage_starts[1]


def p1_gate(run_dir: Path, checkpoint: Path, episodes: int, device: torch.device) -> dict[str, Any]:
    """Evaluate the can squeeze on the end-of-P1 ``checkpoint`` (``episodes`` per trigger level,
    11 levels), write ``<run>/p1_gate.json`` and say whether r clears :data:`P1_GATE_R`."""
    import json

    from forcegrip_rl.recipes.evaluate import can_squeeze

    result = can_squeeze(checkpoint, episodes, levels=[k / 10 for k in range(11)], device=str(device))
    r = result["pearson_r"]
    summary = {
        "epoch": result["epoch"],
        "checkpoint": str(checkpoint),
        "episodes_per_level": episodes,
        "pearson_r": r if math.isfinite(r) else None,
        "threshold": P1_GATE_R,
        "passed": bool(math.isfinite(r) and r >= P1_GATE_R),
        "points": result["points"],  # held (trigger, grip) points r is computed over
        "dropped_per_level": result["dropped_per_level"],
    }
    atomic_write(run_dir / "p1_gate.json", json.dumps(summary, indent=1) + "\n")
    verdict = "passes" if summary["passed"] else "fails: this policy is unlikely to follow the trigger later"
    shown = f"{r:.3f}" if math.isfinite(r) else "undefined"
    notice(
        f"P1 gate at epoch {result['epoch']}: can-squeeze r = {shown} over {result['points']} held points, "
        f"{sum(result['dropped_per_level'])} cans dropped (threshold {P1_GATE_R}) {verdict}"
    )
    return summary


# ------------------------------------------------------------------------------------ logging
def epoch_stats(batch: TensorDictBase) -> dict[str, float]:
    """Per-decision means of reward and env stats, ESR and the return/length of the episodes that
    finished in the rollout (the env's ``RewardSum`` / ``StepCounter`` at their last decision)."""
    nxt = batch["next"]
    done, term = nxt["done"].squeeze(-1), nxt["terminated"].squeeze(-1)
    returns = nxt["episode_reward"].squeeze(-1)[done]
    lengths = nxt["step_count"].squeeze(-1)[done].float()
    stats = {"reward": nxt["reward"].mean().item()}
    stats |= {k: v.mean().item() for k, v in nxt["stats"].items()}
    stats["grip_error_kgf"] = (nxt["stats", "grip_kgf"] - nxt["stats", "target_kgf"]).abs().mean().item()
    stats["esr"] = episode_success_ratio(done, term)
    stats["episodes"] = int(done.sum())
    stats["episode_return"] = returns.mean().item() if len(returns) else math.nan
    stats["episode_length"] = lengths.mean().item() if len(lengths) else math.nan
    return stats


# ------------------------------------------------------------------------------------ train
def _resume_check(point: ResumePoint, cfg: RecipeConfig, world_size: int) -> RecipeConfig:
    """``cfg`` moved to the resume point's run directory, after the checks that need no env:
    settings a run keeps (network, curriculum, seed) and the world size."""
    run_dir = point.run_dir
    # the recorded root and name where they still lead here (config.toml stays as it was), else the
    # directory's absolute path (a moved or copied run; a relative one would depend on the cwd)
    if not same_path(Path(cfg.run.root) / cfg.run.name, run_dir):
        home = run_dir.resolve()
        cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, root=str(home.parent), name=home.name))
    conflicts = resume_conflicts(
        config_from_dict(point.checkpoint["config"], notify_deprecated=False), cfg, point.epoch
    )
    if conflicts:
        raise ConfigError(
            f"cannot resume {run_dir} with changed {', '.join(conflicts)}: a run keeps its network, "
            "curriculum and seed; start a new run (another run.name) for these"
        )
    written_by = point.checkpoint.get("world_size", 1)
    if written_by != world_size:
        raise CheckpointError(
            f"{point.checkpoint['path']} was written by {written_by} rank(s); this job has {world_size}"
        )
    return cfg


def _load_state(point: ResumePoint, agent, optimizer, scheduler, curriculum, env, cfg: RecipeConfig, rank: int):
    """Load the checkpoint into the freshly built objects. ``ppo.lr``, ``ppo.adam_eps`` and the lr
    schedule of ``cfg`` apply from the resume epoch on (the optimizer's state alone would bring
    back the old ones; unchanged, they give the same values), and so does ``ppo.fused_adam``; the
    adaptive schedule keeps the rate it had reached (clamped to ``ppo.lr_min`` .. ``ppo.lr_max``)."""
    ckpt = point.checkpoint
    try:
        agent.load_state_dict(ckpt["model"])
        if "optimizer" in ckpt:
            optimizer.load_state_dict(with_adam_implementation(ckpt["optimizer"], cfg.ppo.fused_adam))
        else:  # a slim checkpoint: the lr is set below, Adam's moments start afresh
            notice(f"{Path(ckpt['path']).name} holds no optimizer state: Adam's moments start afresh")
        scheduler.load_state_dict(ckpt["lr_scheduler"])
        curriculum.load_state_dict(ckpt["curriculum"])
    except (KeyError, RuntimeError, ValueError) as err:
        detail = " ".join(str(err).split())[:300]
        raise CheckpointError(f"{ckpt['path']} does not fit this config: {detail}") from err
    scheduler.base_lrs = [cfg.ppo.lr] * len(optimizer.param_groups)
    for group, factor in zip(optimizer.param_groups, scheduler.lr_lambdas, strict=True):
        if cfg.ppo.lr_schedule == "adaptive":  # the rate the run had adapted to, within the bounds
            group["lr"] = min(max(group["lr"], cfg.ppo.lr_min), cfg.ppo.lr_max)
        else:
            group["lr"] = cfg.ppo.lr * factor(scheduler.last_epoch)
        group["eps"] = cfg.ppo.adam_eps
    rng = ckpt["rng"]
    if not set_rng_state(rng[rank] if isinstance(rng, list) else rng, env):
        notice(
            f"{Path(ckpt['path']).name} was saved on another device type: the env's random stream "
            "restarts from a seed derived from the saved one (the run goes on, not bit-exact)"
        )


def _write_config(path: Path, text: str) -> Path | None:
    """Write the run's resolved config to ``path``; a different file already there (a resume with
    other settings, or a file a user kept in the directory) is kept as ``config.toml.<UTC>.old``
    first, and its new name returned."""
    kept = None
    try:
        old = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        old = text
    except (OSError, UnicodeDecodeError):
        old = None
    if old != text:
        kept = aside_path(path, f"{utc_stamp()}.old")
        os.replace(path, kept)
    atomic_write(path, text)
    return kept


def train(
    cfg: RecipeConfig,
    *,
    resume: str | Path | ResumePoint | None = None,
    stop_at: int | None = None,
    max_minutes: float | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Train (or continue training) a ForceGrip policy.

    Args:
        cfg: the full config; when resuming, the checkpoint's config (``main`` loads it), changed
            only where continuing makes sense (``config.resume_conflicts`` names the rest).
        resume: run directory (its newest readable checkpoint), a checkpoint file in one (it must
            be the newest), or a :func:`~forcegrip_rl.runs.resume_point`. The run continues in
            that directory, whatever ``run.root`` / ``run.name`` say.
        stop_at: stop after this many completed epochs (checkpointing there) instead of
            ``run.epochs``, e.g. to split a run into time slices; the lr schedule still spans
            ``run.epochs``.
        max_minutes: stop cleanly, with a checkpoint, before an epoch that would end past this
            many minutes of training (judged by the longest epoch so far), e.g. inside a GPU call's
            time limit; ``stopped`` is then ``"max-minutes"``.
        verbose: let wandb print its own messages.

    Every check (the run directory's lock, config and checkpoint compatibility, the env and model
    built and the checkpoint loaded into them) passes before the run directory is written to.
    SIGINT/SIGTERM end the epoch under way, write its checkpoint and return with ``stopped``
    set; a second one raises :class:`~forcegrip_rl.runs.StopNow`. A non-finite loss, gradient
    or parameter raises :class:`~forcegrip_rl.runs.NonFiniteError` before that epoch is
    checkpointed.

    Returns:
        ``{"run_dir", "checkpoint", "epoch", "agent_steps", "metrics", "stopped", "param_checksum"}``:
        the last checkpoint's path, the completed epochs and agent steps (decisions summed over
        envs), the last epoch's log row and the signal that stopped the run (or None).
    """
    device = resolve_device(cfg.run.device)
    ddp, device = distributed.setup(device)  # torchrun: this rank's process group and device
    cfg = resolve_device_defaults(cfg, device)
    config_to_dict(cfg)  # a config the run could not save fails here, before its directory is made
    point = resume_point(resume) if isinstance(resume, (str, Path)) else resume
    if point is not None:
        cfg = _resume_check(point, cfg, ddp.world_size)
    run = RunDirectory(Path(cfg.run.root) / cfg.run.name)
    start = point.epoch if point is not None else 0
    end = min(cfg.run.epochs, stop_at) if stop_at is not None else cfg.run.epochs
    if start >= end:
        raise ConfigError(
            f"{run.path} is at epoch {start} already: nothing to train up to epoch {end}; "
            "raise run.epochs (--set run.epochs=N) to continue it"
        )
    with GracefulStop() as stop, run.locked() if ddp.is_main else contextlib.nullcontext():
        if point is None and run.checkpoints:
            raise ConfigError(
                f"{run.path} already holds checkpoints: pass --resume {run.path} or choose another run.name"
            )
        ddp.barrier()  # every rank has checked for existing checkpoints before rank 0 writes
        return _train(cfg, run, point, start, end, stop, ddp, device, verbose, max_minutes)


def _cpu_cost_note(cfg: RecipeConfig, epochs: int) -> None:
    """Say what a CPU run costs before it starts, when it is far larger than the CPU default."""
    default = DEVICE_DEFAULTS["cpu"]
    default_steps = default["epochs"] * default["num_envs"] * default["rollout_steps"]
    total = epochs * cfg.env.num_envs * cfg.ppo.rollout_steps
    if total > CPU_COST_NOTE_FACTOR * default_steps:
        notice(
            f"{epochs} epochs x {cfg.env.num_envs} envs x {cfg.ppo.rollout_steps} decisions on the CPU = "
            f"{total:,} agent steps, {total / default_steps:.0f}x the CPU default run: hours to days here "
            "(the progress bar estimates it after the first epochs; --set run.epochs=N trains less)"
        )


def _train(
    cfg: RecipeConfig,
    run: RunDirectory,
    point: ResumePoint | None,
    start: int,
    end: int,
    stop: GracefulStop,
    ddp: distributed.Distributed,
    device: torch.device,
    verbose: bool,
    max_minutes: float | None = None,
) -> dict[str, Any]:
    """:func:`train` once the run directory is locked: build, load, write, loop."""
    seed = cfg.run.seed + 1000 * ddp.rank  # rank-dependent env and sampling streams
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    if ddp.is_main and device.type == "cpu":
        _cpu_cost_note(cfg, end - start)
    try:
        env = make_env(cfg.env, cfg.env.num_envs, device, seed)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"cannot build the env from this config: {err}") from err
    curriculum = env.curriculum
    agent = make_agent(cfg.model, device, group_sizes(env.observation_spec))
    ddp.broadcast_parameters(agent)  # every rank starts from rank 0's weights
    loss_module, gae = make_loss(agent, cfg.ppo)
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = cfg.run.tf32
    optimizer = make_optimizer(loss_module, cfg.ppo)
    scheduler = make_lr_scheduler(optimizer, cfg.ppo, cfg.run.epochs)
    agent_steps = 0
    if point is not None:
        _load_state(point, agent, optimizer, scheduler, curriculum, env, cfg, ddp.rank)
        agent_steps = point.checkpoint["agent_steps"]
        if start % cfg.run.reset_every:
            notice(
                f"resuming at epoch {start}, not a multiple of run.reset_every={cfg.run.reset_every}: "
                "every env starts from a fresh reset, so the run is not bit-identical to an uninterrupted one"
            )

    # ---- every check passed: only now is the run directory written to (rank 0 alone)
    log = wb = None
    logged_to_wandb = 0  # epochs this run's wandb run already holds (logged before an interruption)
    if ddp.is_main:
        identity, fork_note = run.identity(point.checkpoint.get("wandb_id") if point is not None else None)
        log = CSVLog(run.path / "log.csv")
        try:
            for path in point.unreadable if point is not None else []:
                aside = aside_path(path, "corrupt")
                os.replace(path, aside)
                notice(f"set aside the unreadable {path.name} as {aside.name}")
            if fork_note:
                notice(fork_note)
            run.write_identity(identity)
            config_kept = _write_config(run.path / "config.toml", dump_toml(cfg))
            stale = run.remove_stale_temporaries()
        except OSError as err:
            raise RunError(f"cannot write to {run.path}: {err.strerror or err}") from err
        if stale:
            notice(f"removed {len(stale)} temporary file(s) a killed write left: {', '.join(p.name for p in stale)}")
        if config_kept is not None:
            notice(f"config.toml: the one that was there differs from this run's: it is kept as {config_kept.name}")
        if fork_note is None:
            logged_to_wandb = log.last_epoch
        dropped = log.restart(start)
        kept = f" (the log as it was is kept as {log.kept_as.name})" if log.kept_as is not None else ""
        if dropped and point is not None:
            span = f"epoch {dropped[0]}" if len(dropped) == 1 else f"epochs {dropped[0]}-{dropped[-1]}"
            notice(f"log.csv: {span} came after the checkpoint and will be trained again{kept}")
        elif log.kept_as is not None and point is None:
            notice(f"{run.path} held a log but no checkpoint: starting it over{kept}")
        if log.unreadable:
            notice(f"log.csv: {log.unreadable} unreadable line(s) left out{kept}")
        with preserved_rng():  # nothing wandb draws may shift the run's streams
            wb = init_wandb(
                run.path,
                identity["id"],
                mode=cfg.run.wandb,
                project=cfg.run.wandb_project,
                config=config_to_dict(cfg),
                verbose=verbose,
            )

    if cfg.run.progress and ddp.is_main:
        tqdm.write(
            f"{run.path}: {cfg.env.num_envs} envs x {cfg.ppo.rollout_steps} decisions on {device}\n"
            + format_parameter_counts(parameter_counts(agent))
        )
    saved = {"epoch": start, "path": Path(point.checkpoint["path"]) if point is not None else None}

    def checkpoint(epoch: int) -> None:
        path = checkpoint_path(run.path, epoch)
        rngs = ddp.gather_objects(rng_state(env))  # each rank's streams, for exact distributed resume
        if ddp.is_main:
            state = {
                "format": CHECKPOINT_FORMAT,
                "epoch": epoch,
                "agent_steps": agent_steps,
                "config": config_to_dict(cfg),
                "model": agent.state_dict(),
                "lr_scheduler": scheduler.state_dict(),
                "curriculum": curriculum.state_dict(),
                "rng": rngs if ddp.enabled else rngs[0],
                "world_size": ddp.world_size,
            }
            if cfg.run.checkpoint_optimizer:
                state["optimizer"] = optimizer.state_dict()
            try:
                save_checkpoint(path, state)
            except CheckpointError as err:  # a full disk: say what is left to resume from
                kept = f"the latest checkpoint is still {saved['path']}" if saved["path"] else "no checkpoint yet"
                raise CheckpointError(f"{err} ({kept})") from err
        ddp.barrier()
        saved.update(epoch=epoch, path=path)

    row: dict[str, Any] = {}
    td = None
    completed, stopping = start, False
    bar = tqdm(
        range(start, end), initial=start, total=end, desc=run.path.name, disable=not (cfg.run.progress and ddp.is_main)
    )
    t_start, longest_epoch, time_up = time.perf_counter(), 0.0, False
    try:
        for epoch in bar:
            if max_minutes is not None:
                time_up = time.perf_counter() - t_start + longest_epoch > 60.0 * max_minutes
            stopping = ddp.any(stop.requested is not None or time_up)  # every rank stops at the same epoch
            if stopping:
                break
            t0 = time.perf_counter()
            curriculum.advance(epoch)
            if td is None or epoch % cfg.run.reset_every == 0:
                td = env.reset()
                if cfg.run.stagger_episodes:
                    stagger_episodes(td, env.config.episode_length, seed * 1_000_003 + epoch)
            batch, td = collect(env, agent, td, cfg.ppo.rollout_steps)
            t_collect = time.perf_counter() - t0
            agent.normalizer.update(batch, reduce=ddp.sum if ddp.enabled else None)  # global statistics
            with torch.no_grad():
                if cfg.ppo.normalize_value:
                    normalize_values(agent, batch, gae, ddp if ddp.enabled else None)
                else:
                    gae(batch)
            losses = update(loss_module, optimizer, batch, cfg.ppo, ddp if ddp.enabled else None)
            lr = losses.pop("lr")  # logged where the column always was (a resumed log keeps its header)
            if cfg.ppo.lr_schedule != "adaptive":
                scheduler.step()
            agent_steps += batch.numel() * ddp.world_size  # the global batch: every rank's envs
            elapsed = time.perf_counter() - t0
            longest_epoch = max(longest_epoch, elapsed)

            row = {"epoch": epoch + 1, "agent_steps": agent_steps, "phase": curriculum.phase}
            row |= epoch_stats(batch)
            row |= env.base_env.sim.pop_solver_stats()  # the epoch's solver iterations: mean / per-step max
            row |= losses
            global_steps = batch.numel() * ddp.world_size
            row |= {
                "lr": lr,
                "sps": global_steps / elapsed,
                "collect_sps": global_steps / t_collect,
                "epoch_s": elapsed,
            }
            if log is not None:
                log.append(row)
            if wb is not None and epoch + 1 > logged_to_wandb:
                wb.log({k: v for k, v in row.items() if not isinstance(v, str)}, step=epoch + 1)
            try:
                check_finite(losses, agent)
            except NonFiniteError as err:
                latest = f"the latest checkpoint is {saved['path']}" if saved["path"] else "no checkpoint was written"
                raise NonFiniteError(
                    f"epoch {epoch + 1}: {err}; stopped without checkpointing it ({latest}); "
                    "lower ppo.lr or ppo.max_grad_norm and resume"
                ) from None
            bar.set_postfix(
                phase=row["phase"], reward=f"{row['reward']:.3f}", esr=f"{row['esr']:.2f}", sps=f"{row['sps']:.0f}"
            )
            completed = epoch + 1
            gate = cfg.run.p1_gate_episodes > 0 and completed == p1_gate_epoch(curriculum)
            if completed % cfg.run.checkpoint_every == 0 or completed == end or gate:
                checkpoint(completed)
            if gate and ddp.is_main:
                p1_gate(run.path, saved["path"], cfg.run.p1_gate_episodes, device)
            if gate:
                ddp.barrier()
        if stopping and completed > saved["epoch"]:
            checkpoint(completed)
    finally:
        bar.close()
        if wb is not None:
            wb.finish()
        env.close()
    params = torch.cat([p.detach().reshape(-1).double().cpu() for p in agent.parameters()])
    checksum = [float(params.sum()), float(params.square().sum())]
    if ddp.enabled and len({tuple(c) for c in ddp.gather_objects(checksum)}) != 1:
        raise RuntimeError("torchrun ranks ended with different parameters")
    ddp.close()
    return {
        "param_checksum": checksum,
        "run_dir": str(run.path),
        "checkpoint": str(saved["path"]) if saved["path"] else None,
        "epoch": completed,
        "agent_steps": agent_steps,
        "metrics": row,
        "stopped": (stop.requested or "max-minutes") if stopping else None,
    }


# ------------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m forcegrip_rl.recipes.ppo",
        description="Train a ForceGrip grip-force policy with PPO (TorchRL).",
    )
    parser.add_argument("recipe", nargs="?", help="TOML recipe file (e.g. recipes/c1.toml); defaults if omitted")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="GROUP.KEY=VALUE",
        help="override one config value (TOML literal), repeatable: --set ppo.lr=3e-4",
    )
    parser.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue the run in this directory from its newest readable checkpoint (or from a checkpoint "
        "file in it, which must be the newest); uses the checkpoint's config, --set still applies",
    )
    parser.add_argument(
        "--stop-at",
        type=int_at_least(1),
        metavar="EPOCH",
        help="stop (with a checkpoint) when the run reaches this epoch (counted from the run's start, not this call's)",
    )
    parser.add_argument(
        "--max-minutes",
        type=float_at_least(0.0, strict=True),
        metavar="M",
        help="stop (with a checkpoint, exit 0) before an epoch would end past M minutes of training",
    )
    parser.add_argument("--wandb", choices=["offline", "online", "disabled"], help="shortcut for --set run.wandb=...")
    parser.add_argument("--device", help="shortcut for --set run.device=... (auto, cpu, cuda, cuda:N)")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config as TOML and exit")
    add_verbose(parser)
    return parser


def _signal_exit(name: str) -> int:
    return 128 + signal.Signals[name].value


def main(argv: Sequence[str] | None = None) -> int:
    if signal.getsignal(signal.SIGINT) is _interrupted_while_starting:  # from here on Ctrl-C stops the run
        signal.signal(signal.SIGINT, signal.default_int_handler)
    args = build_parser().parse_args(argv)
    overrides = list(args.overrides)
    if args.wandb:
        overrides.append(f"run.wandb={args.wandb}")
    if args.device:
        overrides.append(f"run.device={args.device}")
    run_dir = None
    try:
        point = None
        if args.resume is not None:
            if args.recipe is not None:
                raise ConfigError("--resume uses the checkpoint's config; pass changes with --set, not a recipe file")
            fixed = [k for k in (o.partition("=")[0].strip() for o in overrides) if k in ("run.name", "run.root")]
            if fixed:
                raise ConfigError(
                    f"--resume continues in {args.resume}, so {' and '.join(fixed)} cannot change; "
                    "to fork a run, copy its directory and resume the copy"
                )
            point = resume_point(args.resume)
            run_dir = point.run_dir
            cfg = apply_overrides(config_from_dict(point.checkpoint["config"], notify_deprecated=False), overrides)
        else:
            cfg = load_config(args.recipe, overrides)
            run_dir = Path(cfg.run.root) / cfg.run.name
        if args.print_config:
            print(dump_toml(resolve_device_defaults(cfg, resolve_device(cfg.run.device))))
            return 0
        quiet_warp(args.verbose)
        result = train(cfg, resume=point, stop_at=args.stop_at, max_minutes=args.max_minutes, verbose=args.verbose)
    except (ConfigError, RunError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (NonFiniteError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except StopNow as err:
        left = f"continue with --resume {run_dir}" if RunDirectory(run_dir).checkpoints else "no checkpoint yet"
        print(f"stopped at once by a second {err.signame}: the epoch under way is lost; {left}", file=sys.stderr)
        return _signal_exit(err.signame)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    if result["stopped"] == "max-minutes":
        where = f"checkpoint {result['checkpoint']}" if result["checkpoint"] else "no epoch fitted, no checkpoint"
        print(
            f"stopped at the --max-minutes budget after epoch {result['epoch']}: {where}; "
            f"continue with --resume {result['run_dir']}"
        )
        return 0
    if result["stopped"] and result["checkpoint"] is None:
        print(f"stopped by {result['stopped']} before the first epoch: no checkpoint, nothing to resume")
        return _signal_exit(result["stopped"])
    if result["stopped"]:
        print(
            f"stopped by {result['stopped']} after epoch {result['epoch']}: checkpoint {result['checkpoint']}; "
            f"continue with --resume {result['run_dir']}"
        )
        return _signal_exit(result["stopped"])
    print(f"done: {result['epoch']} epochs, {result['agent_steps']} agent steps, checkpoint {result['checkpoint']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
