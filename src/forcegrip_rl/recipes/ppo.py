"""PPO training of the ForceGrip grip-force policy.

    python -m forcegrip_rl.recipes.ppo recipes/c1.toml --set ppo.lr=1e-4
    python -m forcegrip_rl.recipes.ppo --resume runs/c1

One epoch, top to bottom (:func:`train`):

1. ``env.curriculum.advance(epoch)`` (the env switches phases by its schedule);
2. every ``run.checkpoint_every`` epochs (and on the first epoch) reset all envs;
3. :func:`collect`: ``ppo.rollout_steps`` decisions of all ``ppo.num_envs`` envs, storing the
   normalized observations the policy saw, its log-probabilities and the critic's values of both
   the observation and the next observation (pre-reset, so time-limit ends bootstrap);
4. fold the rollout's raw observations into the running normalizer;
5. GAE advantages (truncation bootstraps, termination does not);
6. :func:`update`: ``ppo.update_epochs`` passes of ``ppo.num_minibatches`` minibatches through
   :func:`gradient_step`, the only place that touches gradients (a DDP/torchrun port averages
   gradients there and gives each rank its own seed and env slice);
7. learning-rate schedule step, CSV + wandb log, checkpoint.

Checkpoints (``<run dir>/checkpoints/epoch_XXXXXX.pt``, written atomically) hold the model
(actor, critic and observation normalizer), optimizer, lr schedule, curriculum state, epoch and
agent-step counters, python/numpy/torch/CUDA RNG states, the env's RNG state and the config.
They hold no simulator state. Envs are therefore reset at every checkpoint epoch, in interrupted
and uninterrupted runs alike, and resuming from a periodic checkpoint (epoch a multiple of
``run.checkpoint_every``) continues bit-exactly on CPU; resuming from any other epoch (the
final checkpoint of a run stopped with ``--stop-at``, say) starts from a fresh reset instead.
Exactness needs ``env.get_rng_state()`` / ``env.set_rng_state(state)`` (or an env drawing only
from torch's global RNG) and a reset that rebuilds every simulator state from that RNG.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import random
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

from forcegrip_rl.eval.metrics import episode_success_ratio
from forcegrip_rl.models import ForceGripAgent, format_parameter_counts, make_agent, parameter_counts
from forcegrip_rl.recipes import distributed
from forcegrip_rl.recipes.config import (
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
)

__all__ = [
    "CheckpointError",
    "collect",
    "find_checkpoint",
    "gradient_step",
    "load_checkpoint",
    "main",
    "make_env",
    "make_loss",
    "save_checkpoint",
    "train",
    "update",
]

CHECKPOINT_FORMAT = "forcegrip-ppo/1"
CHECKPOINT_KEYS = (
    "format",
    "epoch",
    "agent_steps",
    "config",
    "model",
    "optimizer",
    "lr_scheduler",
    "curriculum",
    "rng",
)
ROLLOUT_KEYS = (
    "obs",
    "obs_norm",
    "action",
    "action_log_prob",
    "state_value",
    *(("next", k) for k in ("reward", "done", "terminated", "truncated", "stats", "state_value")),
)
"""What :func:`collect` stores per decision: policy inputs and outputs, values, and the
transition's outcome (the next observation is dropped once its value is computed)."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or not a ForceGrip PPO checkpoint."""


# ------------------------------------------------------------------------------------ env
def make_env(env_kwargs: dict[str, Any], num_envs: int, device: torch.device, seed: int) -> EnvBase:
    """``forcegrip_rl.envs.make_env(EnvConfig(**env_kwargs), ...)`` (imported here, lazily)."""
    from forcegrip_rl.envs import EnvConfig
    from forcegrip_rl.envs import make_env as make_forcegrip_env

    return make_forcegrip_env(EnvConfig(**env_kwargs), num_envs, device, seed)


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
    """Per-epoch learning-rate factor: constant 1, linear 1 -> 0, or cosine 1 -> 0 over ``epochs``."""
    shapes = {
        "constant": lambda e: 1.0,
        "linear": lambda e: max(0.0, 1.0 - e / epochs),
        "cosine": lambda e: 0.5 * (1.0 + math.cos(math.pi * min(e, epochs) / epochs)),
    }
    return torch.optim.lr_scheduler.LambdaLR(optimizer, shapes[ppo.lr_schedule])


# ------------------------------------------------------------------------------------ rollout
@torch.no_grad()
def collect(
    env: EnvBase, agent: ForceGripAgent, td: TensorDictBase, steps: int
) -> tuple[TensorDictBase, TensorDictBase]:
    """Run ``steps`` decisions from ``td`` (auto-resetting finished envs).

    Returns the (N, steps) batch of ``ROLLOUT_KEYS`` and the observation to continue from.
    """
    frames = []
    with set_exploration_type(ExplorationType.RANDOM):  # the actor's default is the deterministic action
        for _ in range(steps):
            agent.policy(td)
            agent.critic(td)
            td, carry = env.step_and_maybe_reset(td)
            agent.value(td["next"])
            frames.append(td.select(*ROLLOUT_KEYS))
            td = carry
    return torch.stack(frames, dim=1), td


class EpisodeTracker:
    """Per-env running return and length, carried across epochs (logging only)."""

    def __init__(self, num_envs: int, device: torch.device):
        self.ret = torch.zeros(num_envs, device=device)
        self.len = torch.zeros(num_envs, device=device)

    def reset(self) -> None:
        self.ret.zero_()
        self.len.zero_()

    def update(self, reward: torch.Tensor, done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Consume (N, T) rewards and done flags; returns returns and lengths of finished episodes."""
        returns, lengths = [], []
        for t in range(reward.shape[1]):
            self.ret += reward[:, t]
            self.len += 1
            d = done[:, t]
            returns.append(self.ret[d].clone())
            lengths.append(self.len[d].clone())
            self.ret[d] = 0.0
            self.len[d] = 0.0
        return torch.cat(returns), torch.cat(lengths)


# ------------------------------------------------------------------------------------ update
def gradient_step(
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    minibatch: TensorDictBase,
    max_grad_norm: float,
    ddp: distributed.Distributed | None = None,
) -> dict[str, torch.Tensor]:
    """One optimizer step on one minibatch; the only place gradients are computed and applied."""
    out = loss_module(minibatch)
    loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if ddp is not None:  # torchrun: average over ranks before clipping, so every rank steps alike
        ddp.average_gradients(loss_module.parameters())
    grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
    optimizer.step()
    logs = {
        k: out[k].detach()
        for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx")
    }
    logs["explained_variance"] = out["explained_variance"].detach().mean()
    logs["grad_norm"] = grad_norm.detach()
    return logs


def update(
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    ppo: PPOConfig,
    ddp: distributed.Distributed | None = None,
) -> dict[str, float]:
    """``ppo.update_epochs`` shuffled passes of ``ppo.num_minibatches`` gradient steps; mean logs."""
    flat = batch.reshape(-1)
    size = flat.shape[0] // ppo.num_minibatches
    logs: list[dict[str, torch.Tensor]] = []
    for _ in range(ppo.update_epochs):
        for idx in torch.randperm(flat.shape[0], device=flat.device).split(size):
            logs.append(gradient_step(loss_module, optimizer, flat[idx], ppo.max_grad_norm, ddp))
    return {k: torch.stack([log[k] for log in logs]).mean().item() for k in logs[0]}


# ------------------------------------------------------------------------------------ checkpoints
def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` to a temporary file, fsync, then atomically rename onto ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def find_checkpoint(path_or_run_dir: str | Path) -> Path:
    """A checkpoint file itself, or the latest ``epoch_*.pt`` of a run directory."""
    path = Path(path_or_run_dir)
    if path.is_file():
        return path
    if path.is_dir():
        candidates = sorted((path / "checkpoints").glob("epoch_*.pt")) or sorted(path.glob("epoch_*.pt"))
        if candidates:
            return candidates[-1]
        raise CheckpointError(f"no checkpoint (epoch_*.pt) in {path} or {path / 'checkpoints'}")
    raise CheckpointError(f"checkpoint {path} does not exist")


def run_dir_of(path: str | Path) -> Path:
    """The run directory a checkpoint or exported policy belongs to (``<run>/checkpoints/*.pt`` and
    ``<run>/export/*.onnx`` -> ``<run>``; a file elsewhere: its folder)."""
    path = Path(path)
    return path.parent.parent if path.parent.name in ("checkpoints", "export") else path.parent


def load_checkpoint(path_or_run_dir: str | Path) -> dict[str, Any]:
    """Read (onto the CPU) and sanity-check a checkpoint; a trusted pickle: load only your own files."""
    path = find_checkpoint(path_or_run_dir)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"cannot read checkpoint {path} (corrupt or not a torch file): {err}") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    state["path"] = str(path)
    return state


def rng_state(env: EnvBase) -> dict[str, Any]:
    """Every RNG the run draws from: python, numpy, torch CPU and CUDA, and the env's own."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "env": env.get_rng_state() if hasattr(env, "get_rng_state") else None,
    }


def set_rng_state(state: dict[str, Any], env: EnvBase) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    if state["env"] is not None:
        env.set_rng_state(state["env"])


# ------------------------------------------------------------------------------------ logging
class CSVLog:
    """``log.csv`` of the run, one row per epoch; on resume, rows after the resume epoch are dropped."""

    def __init__(self, path: Path, resume_epoch: int | None):
        self.path = path
        self.fields: list[str] | None = None
        rows: list[dict[str, str]] = []
        if resume_epoch is not None and path.exists():
            with open(path, newline="") as f:
                reader = csv.DictReader(f)
                self.fields = reader.fieldnames
                rows = [r for r in reader if int(r["epoch"]) <= resume_epoch]
        if self.fields:
            self._write(rows, "w")
        elif path.exists():
            path.unlink()

    def _write(self, rows: list[dict[str, Any]], mode: str) -> None:
        with open(self.path, mode, newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields)
            if mode == "w" or f.tell() == 0:
                writer.writeheader()
            writer.writerows(rows)

    def append(self, row: dict[str, Any]) -> None:
        if self.fields is None:
            self.fields = list(row)
        self._write([row], "a")


def epoch_stats(batch: TensorDictBase, tracker: EpisodeTracker) -> dict[str, float]:
    """Per-decision means of reward and env stats, ESR and finished-episode return/length."""
    nxt = batch["next"]
    done, term = nxt["done"].squeeze(-1), nxt["terminated"].squeeze(-1)
    returns, lengths = tracker.update(nxt["reward"].squeeze(-1), done)
    stats = {"reward": nxt["reward"].mean().item()}
    stats |= {k: v.mean().item() for k, v in nxt["stats"].items()}
    stats["grip_error_kgf"] = (nxt["stats", "grip_kgf"] - nxt["stats", "target_kgf"]).abs().mean().item()
    stats["esr"] = episode_success_ratio(done, term)
    stats["episodes"] = int(done.sum())
    stats["episode_return"] = returns.mean().item() if len(returns) else math.nan
    stats["episode_length"] = lengths.mean().item() if len(lengths) else math.nan
    return stats


def init_wandb(cfg: RecipeConfig, run_dir: Path, run_id: str):
    """A wandb run (files under ``run_dir/wandb``), or None when ``run.wandb = "disabled"``."""
    if cfg.run.wandb == "disabled":
        return None
    import wandb

    return wandb.init(
        project=cfg.run.wandb_project,
        name=cfg.run.name,
        id=run_id,
        resume="allow",
        dir=str(run_dir),
        mode=cfg.run.wandb,
        config=config_to_dict(cfg),
    )


# ------------------------------------------------------------------------------------ train
def train(cfg: RecipeConfig, *, resume: str | Path | None = None, stop_at: int | None = None) -> dict[str, Any]:
    """Train (or continue training) a ForceGrip policy.

    Args:
        cfg: the full config; when resuming, the checkpoint's config (``main`` loads it), changed
            only where continuing makes sense (e.g. ``run.epochs``, ``run.wandb``).
        resume: checkpoint file or run directory (its latest checkpoint) to continue from.
        stop_at: stop after this many completed epochs (checkpointing there) instead of
            ``run.epochs``, e.g. to split a run into time slices; the lr schedule still spans
            ``run.epochs``.

    Returns:
        ``{"run_dir", "checkpoint", "epoch", "agent_steps", "metrics"}``: the last checkpoint's
        path, the completed epochs and agent steps (decisions summed over envs), and the last
        epoch's log row.
    """
    device = resolve_device(cfg.run.device)
    ddp, device = distributed.setup(device)  # torchrun: this rank's process group and device
    cfg = resolve_device_defaults(cfg, device)
    ckpt = load_checkpoint(resume) if resume is not None else None
    run_dir = Path(cfg.run.root) / cfg.run.name
    ckpt_dir = run_dir / "checkpoints"
    if ckpt is None and any(ckpt_dir.glob("epoch_*.pt")):
        raise ConfigError(f"{run_dir} already holds checkpoints: pass --resume {run_dir} or choose another run.name")
    ddp.barrier()  # every rank has checked for existing checkpoints before rank 0 writes
    start = ckpt["epoch"] if ckpt is not None else 0
    end = min(cfg.run.epochs, stop_at) if stop_at is not None else cfg.run.epochs
    log = wb = None
    wandb_id = ckpt.get("wandb_id") if ckpt is not None else None
    wandb_id = wandb_id or f"{cfg.run.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if ddp.is_main:  # rank 0 alone logs and checkpoints
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.toml").write_text(dump_toml(cfg), encoding="utf-8")
        log = CSVLog(run_dir / "log.csv", resume_epoch=start if ckpt is not None else None)
        wb = init_wandb(cfg, run_dir, wandb_id)  # before seeding: nothing it draws can shift the RNG streams

    seed = cfg.run.seed + 1000 * ddp.rank  # rank-dependent env and sampling streams
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    env = make_env(cfg.env, cfg.ppo.num_envs, device, seed)
    if not hasattr(env, "get_rng_state"):
        warnings.warn(
            "env has no get_rng_state(): resume is exact only if the env draws from torch's global RNG", stacklevel=2
        )
    curriculum = env.curriculum
    agent = make_agent(cfg.model, device)
    ddp.broadcast_parameters(agent)  # every rank starts from rank 0's weights
    loss_module, gae = make_loss(agent, cfg.ppo)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.ppo.lr, eps=cfg.ppo.adam_eps)
    scheduler = make_lr_scheduler(optimizer, cfg.ppo, cfg.run.epochs)

    agent_steps = 0
    if ckpt is not None:
        agent.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["lr_scheduler"])
        curriculum.load_state_dict(ckpt["curriculum"])
        agent_steps = ckpt["agent_steps"]
        rng = ckpt["rng"]
        if isinstance(rng, list) and len(rng) != ddp.world_size:
            raise CheckpointError(f"checkpoint was written by {len(rng)} ranks; this job has {ddp.world_size}")
        set_rng_state(rng[ddp.rank] if isinstance(rng, list) else rng, env)
        if start % cfg.run.checkpoint_every:
            warnings.warn(
                f"resuming at epoch {start}, not a multiple of run.checkpoint_every={cfg.run.checkpoint_every}: "
                "envs start from a fresh reset, so the run is not bit-identical to an uninterrupted one",
                stacklevel=2,
            )
    tracker = EpisodeTracker(cfg.ppo.num_envs, device)
    if cfg.run.progress and ddp.is_main:
        tqdm.write(
            f"{run_dir}: {cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps} decisions on {device}\n"
            + format_parameter_counts(parameter_counts(agent))
        )

    def checkpoint(epoch: int) -> Path:
        path = ckpt_dir / f"epoch_{epoch:06d}.pt"
        rngs = ddp.gather_objects(rng_state(env))  # each rank's streams, for exact distributed resume
        if not ddp.is_main:
            ddp.barrier()
            return path
        save_checkpoint(
            path,
            {
                "format": CHECKPOINT_FORMAT,
                "epoch": epoch,
                "agent_steps": agent_steps,
                "config": config_to_dict(cfg),
                "model": agent.state_dict(),
                "optimizer": optimizer.state_dict(),
                "lr_scheduler": scheduler.state_dict(),
                "curriculum": curriculum.state_dict(),
                "rng": rngs if ddp.enabled else rngs[0],
                "world_size": ddp.world_size,
                "wandb_id": wandb_id,
            },
        )
        ddp.barrier()
        return path

    last_path = Path(ckpt["path"]) if ckpt is not None else None
    row: dict[str, Any] = {}
    td = None
    bar = tqdm(
        range(start, end), initial=start, total=end, desc=cfg.run.name, disable=not (cfg.run.progress and ddp.is_main)
    )
    for epoch in bar:
        t0 = time.perf_counter()
        curriculum.advance(epoch)
        if td is None or epoch % cfg.run.checkpoint_every == 0:
            td = env.reset()
            tracker.reset()
        batch, td = collect(env, agent, td, cfg.ppo.rollout_steps)
        t_collect = time.perf_counter() - t0
        agent.normalizer.update(batch, reduce=ddp.sum if ddp.enabled else None)  # global statistics
        with torch.no_grad():
            gae(batch)
        losses = update(loss_module, optimizer, batch, cfg.ppo, ddp if ddp.enabled else None)
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        agent_steps += batch.numel() * ddp.world_size  # the global batch: every rank's envs
        elapsed = time.perf_counter() - t0

        row = {"epoch": epoch + 1, "agent_steps": agent_steps, "phase": curriculum.phase}
        row |= epoch_stats(batch, tracker)
        row |= losses
        global_steps = batch.numel() * ddp.world_size
        row |= {"lr": lr, "sps": global_steps / elapsed, "collect_sps": global_steps / t_collect, "epoch_s": elapsed}
        if log is not None:
            log.append(row)
        if wb is not None:
            wb.log({k: v for k, v in row.items() if not isinstance(v, str)}, step=epoch + 1)
        bar.set_postfix(
            phase=row["phase"], reward=f"{row['reward']:.3f}", esr=f"{row['esr']:.2f}", sps=f"{row['sps']:.0f}"
        )
        if (epoch + 1) % cfg.run.checkpoint_every == 0 or epoch + 1 == end:
            last_path = checkpoint(epoch + 1)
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
        "run_dir": str(run_dir),
        "checkpoint": str(last_path),
        "epoch": max(start, end),
        "agent_steps": agent_steps,
        "metrics": row,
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
        metavar="PATH_OR_RUN_DIR",
        help="continue from a checkpoint file or a run directory's latest checkpoint "
        "(uses the checkpoint's config; --set still applies)",
    )
    parser.add_argument("--stop-at", type=int, metavar="EPOCH", help="stop (with a checkpoint) after this many epochs")
    parser.add_argument("--wandb", choices=["offline", "online", "disabled"], help="shortcut for --set run.wandb=...")
    parser.add_argument("--device", help="shortcut for --set run.device=... (auto, cpu, cuda, cuda:N)")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config as TOML and exit")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    overrides = list(args.overrides)
    if args.wandb:
        overrides.append(f"run.wandb={args.wandb}")
    if args.device:
        overrides.append(f"run.device={args.device}")
    try:
        if args.resume is not None:
            if args.recipe is not None:
                raise ConfigError("--resume uses the checkpoint's config; pass changes with --set, not a recipe file")
            cfg = apply_overrides(config_from_dict(load_checkpoint(args.resume)["config"]), overrides)
        else:
            cfg = load_config(args.recipe, overrides)
        if args.print_config:
            print(dump_toml(resolve_device_defaults(cfg, resolve_device(cfg.run.device))))
            return 0
        result = train(cfg, resume=args.resume, stop_at=args.stop_at)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"done: {result['epoch']} epochs, {result['agent_steps']} agent steps, checkpoint {result['checkpoint']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
