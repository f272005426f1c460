"""Evaluate a trained ForceGrip policy: Table 2 metrics or the can-squeeze study.

    python -m forcegrip_rl.recipes.evaluate --checkpoint runs/c1 --episodes 1000
    python -m forcegrip_rl.recipes.evaluate --checkpoint runs/c1 --can-squeeze --episodes 5

Table 2 mode rolls out the deterministic policy (``--stochastic`` samples instead) from a reset of
every env, keeps the first ``ceil(K / N)`` (or one fewer) finished episodes of each env so that
exactly K episodes count, and writes ESR / PR / FR as JSON and a markdown table next to the
paper's numbers. The env runs in the curriculum's last stage (``--phase final``, the default: the
whole task, trigger variation and wrist motion, as the paper's Table 2), whatever epoch the
checkpoint reached; ``--phase trained`` runs the phase of the checkpoint's last trained epoch
instead (a run's progress in its own phase). ``--set env.key=value`` changes any ``EnvConfig`` field.

Can-squeeze mode builds the env with two extra ``EnvConfig`` fields the env provides for it:
``object_shape = "can"`` (a fixed beverage-can-sized cylinder) and ``trigger_levels = [u0, u1,
...]`` (env i holds the trigger constant at ``trigger_levels[i % len]`` for whole episodes). Each
level runs K episodes in ``--num-envs / levels`` envs side by side; each episode, after ``--settle-steps``
decisions, gives one point
(mean trigger, mean measured grip force); the result is Pearson r (paper: 0.884), a JSON file and
a scatter PNG. The wrist is still (a user holding the can; ``--set env.wrist_motion=true`` shakes it
as P3 does), and the JSON counts the episodes that dropped the can at each level (those that end
before the settling decisions give no point).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from forcegrip_rl.envs import EnvConfig, ForceGripTransformedEnv
from forcegrip_rl.eval.metrics import (
    PAPER_CAN_SQUEEZE_R,
    PAPER_TABLE2,
    can_squeeze_points,
    counted_episode_ends,
    pearson_r,
    table2_metrics,
)
from forcegrip_rl.eval.plots import can_squeeze_figure
from forcegrip_rl.models import ForceGripAgent
from forcegrip_rl.recipes.cli import add_verbose, int_at_least
from forcegrip_rl.recipes.config import ConfigError, merged_tables, parse_overrides, resolve_device
from forcegrip_rl.recipes.sources import OBJECTS, object_overrides
from forcegrip_rl.recipes.trained import PHASES, checkpoint_env, env_config, load_agent, paper_label
from forcegrip_rl.runs import (
    RunError,
    atomic_write,
    find_checkpoint,
    load_checkpoint,
    quiet_warp,
    run_dir_of,
    write_json,
)
from forcegrip_rl.viz.replay import VIDEO_FORMATS, ReplayRecorder

__all__ = ["can_squeeze", "evaluate", "main", "markdown_table", "rollout"]

KEEP_KEYS = [("next", k) for k in ("reward", "done", "terminated", "truncated", "stats")]


def episode_quota(episodes: int, envs: int, device) -> torch.Tensor:
    """(envs,) episodes each env contributes so that together they give exactly ``episodes``: the first
    ``episodes mod envs`` envs (all, when it divides) ``ceil(episodes / envs)``, the others one fewer."""
    per_env = math.ceil(episodes / envs)
    quota = torch.full((envs,), per_env, device=device)
    quota[episodes - (per_env - 1) * envs :] = per_env - 1
    return quota


@torch.no_grad()
def rollout(
    env: ForceGripTransformedEnv,
    agent: ForceGripAgent,
    episodes_per_env: int,
    episode_length: int,
    deterministic: bool = True,
    progress: bool = False,
    recorder: ReplayRecorder | None = None,
) -> TensorDictBase:
    """Step all envs from a reset until each finished ``episodes_per_env`` episodes (at most
    ``episodes_per_env * episode_length`` decisions; ``progress``: a progress bar over them).
    ``recorder`` renders the first episode of its env (every decision up to the one that ends it).

    Returns the (N, T) ``("next", reward|done|terminated|truncated|stats)`` entries.
    """
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    finished = torch.zeros(env.batch_size, dtype=torch.long, device=env.device)
    frames = []
    limit = episodes_per_env * episode_length
    with (
        set_exploration_type(exploration),
        tqdm(total=limit, desc="decisions", disable=not progress, leave=False) as bar,
    ):
        for _ in range(limit):
            td, carry = env.step_and_maybe_reset(agent.policy(td))
            frames.append(td.select(*KEEP_KEYS))
            done = td["next", "done"].reshape(finished.shape)
            if recorder is not None and not bool(done[recorder.world]):  # after a done: the next episode
                stats, w = td["next", "stats"], recorder.world
                recorder.capture(float(stats["trigger"].reshape(-1)[w]), float(stats["grip_kgf"].reshape(-1)[w]))
            elif recorder is not None:
                recorder = None
            finished += done.long()
            td = carry
            bar.update()
            if bool((finished >= episodes_per_env).all()):
                break
    return torch.stack(frames, dim=1)


def _recorder(
    env: ForceGripTransformedEnv, video: Path | None, keyframes: int, world: int = 0
) -> ReplayRecorder | None:
    """A recorder of env ``world`` to ``video`` and ``keyframes`` PNGs beside it (None if neither is wanted)."""
    if video is None and not keyframes:
        return None
    stem = video.with_suffix("") if video is not None else None
    return ReplayRecorder(
        env.base_env.sim,
        env.config.episode_length,
        env.config.f_max,
        video=video,
        keyframes=keyframes,
        keyframe_stem=stem,
        world=world,
    )


def evaluate(
    checkpoint: str | Path,
    episodes: int,
    *,
    num_envs: int | None = None,
    device: str = "auto",
    seed: int = 12345,
    deterministic: bool = True,
    env_overrides: Mapping[str, Any] | None = None,
    phase: str = "final",
    progress: bool = False,
    video: Path | None = None,
    keyframes: int = 0,
) -> dict[str, Any]:
    """Table 2 metrics (ESR in [0, 1], PR, FR) of a checkpoint over exactly ``episodes`` episodes,
    in the curriculum ``phase`` (:func:`~forcegrip_rl.recipes.trained.checkpoint_env`: ``"final"``,
    the whole task, or ``"trained"``).

    ``num_envs`` defaults to ``min(episodes, env.num_envs of the training run)``. ``video``
    (``.gif`` / ``.mp4``) and ``keyframes`` (PNGs ``<video stem>_frameNNNN.png``) render env 0's
    first episode.
    """
    if episodes < 1 or (num_envs is not None and num_envs < 1):
        raise ConfigError(f"episodes and num_envs must be >= 1, got {episodes} and {num_envs}")
    ckpt = load_checkpoint(checkpoint)
    dev = resolve_device(device)
    cfg, agent = load_agent(ckpt, dev)
    torch.manual_seed(seed)
    n = num_envs or min(episodes, cfg.env.num_envs)
    quota = episode_quota(episodes, n, dev)
    per_env = int(quota[0])
    quota = quota.unsqueeze(1)
    env = checkpoint_env(cfg, ckpt, n, dev, seed, env_overrides or {}, phase)
    stage = env.curriculum.stage
    recorder = _recorder(env, video, keyframes)
    data = rollout(env, agent, per_env, env.config.episode_length, deterministic, progress, recorder)["next"]
    rendered = recorder.close() if recorder is not None else []
    env.close()
    metrics = table2_metrics(
        data["stats", "force_reward"], data["stats", "proximity_reward"], data["done"], data["terminated"], quota
    )
    label = paper_label(cfg)
    return {
        "checkpoint": ckpt["path"],
        "epoch": ckpt["epoch"],
        "label": label,
        **metrics,
        "paper": PAPER_TABLE2.get(label),
        "phase": phase,
        "stage": stage,
        "deterministic": deterministic,
        "num_envs": n,
        "seed": seed,
        "env_overrides": dict(env_overrides or {}),
        "rendered": [str(f) for f in rendered],
    }


def markdown_table(result: Mapping[str, Any]) -> str:
    """ESR (%), PR, FR of :func:`evaluate`'s result beside the paper's Table 2 column."""
    paper = result.get("paper") or {}
    stage = f", {result['stage']}" if result.get("stage") else ""  # results written before 2026-12-21 lack it
    ours = f"this run (epoch {result['epoch']}, {result['episodes']} episodes{stage})"
    lines = [f"| metric | {ours} | paper {result['label']} |", "|---|---|---|"]
    for key, name, fmt, factor in (
        ("esr", "ESR (%)", ".2f", 100.0),
        ("pr", "PR", ".3f", 1.0),
        ("fr", "FR", ".3f", 1.0),
    ):
        ref = format(paper[key] * factor, fmt) if key in paper else "-"
        lines.append(f"| {name} | {format(result[key] * factor, fmt)} | {ref} |")
    return "\n".join(lines) + "\n"


def can_squeeze(
    checkpoint: str | Path,
    episodes: int,
    *,
    levels: Sequence[float],
    settle_steps: int = 30,
    num_envs: int | None = None,
    device: str = "auto",
    seed: int = 12345,
    deterministic: bool = True,
    env_overrides: Mapping[str, Any] | None = None,
    progress: bool = False,
    video: Path | None = None,
    keyframes: int = 0,
) -> dict[str, Any]:
    """Can-squeeze study: exactly ``episodes`` episodes at each trigger level; Pearson r and the points
    (r is NaN, null in the JSON, with fewer than two points). ``video`` and ``keyframes`` render
    the first episode of the last level's first env (as in :func:`evaluate`).

    ``num_envs`` (a multiple of ``len(levels)``; default ``len(levels) x min(episodes, max(1, training
    envs // len(levels)))``): env i holds level ``i % len(levels)``, so each level runs in ``num_envs / len(levels)``
    envs side by side and its episodes are split among them as in :func:`evaluate`."""
    ckpt = load_checkpoint(checkpoint)
    dev = resolve_device(device)
    cfg, agent = load_agent(ckpt, dev)
    torch.manual_seed(seed)
    overrides = {
        "object_shape": "can",
        "trigger_levels": [float(u) for u in levels],
        "wrist_motion": False,
        **(env_overrides or {}),
    }
    length = env_config(cfg.env, overrides).episode_length
    if episodes < 1 or not 0 <= settle_steps < length:
        raise ConfigError(
            f"episodes must be >= 1 and settle_steps in [0, {length}) (the episode length), "
            f"got {episodes} and {settle_steps}"
        )
    n_levels = len(levels)
    if num_envs is not None and (num_envs < 1 or num_envs % n_levels):
        raise ConfigError(f"num_envs must be a multiple of the {n_levels} trigger levels, got {num_envs}")
    copies = num_envs // n_levels if num_envs else min(episodes, max(1, cfg.env.num_envs // n_levels))
    # env i = copy i // levels of level i % levels: each level's copies share its episodes as Table 2's envs do
    copy_quota = episode_quota(episodes, copies, dev)
    per_env = int(copy_quota[0])
    quota = copy_quota.repeat_interleave(n_levels).unsqueeze(1)
    env = checkpoint_env(cfg, ckpt, copies * n_levels, dev, seed, overrides)
    f_max = env.config.f_max  # [kgf] at u = 1
    recorder = _recorder(env, video, keyframes, world=n_levels - 1)
    data = rollout(env, agent, per_env, length, deterministic, progress, recorder)["next"]
    rendered = recorder.close() if recorder is not None else []
    env.close()
    u, grip = can_squeeze_points(data["stats", "trigger"], data["stats", "grip_kgf"], data["done"], settle_steps, quota)
    ends = counted_episode_ends(data["done"], quota)  # (envs, T)
    dropped = ends & data["terminated"].reshape(ends.shape)
    per_level, dropped = (x.reshape(copies, n_levels, -1).sum((0, 2)) for x in (ends, dropped))
    return {
        "checkpoint": ckpt["path"],
        "epoch": ckpt["epoch"],
        "pearson_r": pearson_r(u, grip) if len(u) >= 2 else math.nan,
        "paper_r": PAPER_CAN_SQUEEZE_R["ForceGrip"],
        "points": len(u),
        "episodes": int(ends.sum()),
        "episodes_per_level": per_level.tolist(),
        "dropped_per_level": dropped.tolist(),
        "levels": [float(v) for v in levels],
        "num_envs": copies * n_levels,
        "f_max_kgf": f_max,
        "trigger": u.tolist(),
        "grip_kgf": grip.tolist(),
        "settle_steps": settle_steps,
        "deterministic": deterministic,
        "seed": seed,
        "env_overrides": overrides,
        "rendered": [str(f) for f in rendered],
    }


def _out_dir(args: argparse.Namespace) -> Path:
    """The output directory (``--out``, else ``<run dir>/eval``), created before any work is done."""
    out = Path(args.out) if args.out else run_dir_of(find_checkpoint(args.checkpoint)) / "eval"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot use {out} as the output directory: {err.strerror or err}") from err
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m forcegrip_rl.recipes.evaluate", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--checkpoint", required=True, help="checkpoint file or run directory (its latest checkpoint)")
    parser.add_argument(
        "--episodes",
        type=int_at_least(1),
        help="episodes in total (Table 2 mode, default 1000) or per trigger level (--can-squeeze, default 64)",
    )
    parser.add_argument(
        "--num-envs",
        type=int_at_least(1),
        help="parallel envs (default: min(episodes, training envs); --can-squeeze: a multiple of the levels, "
        "default levels x min(episodes, training envs // levels))",
    )
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--seed", type=int, default=12345, help="env and policy seed (default: %(default)s)")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the deterministic policy")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="env.KEY=VALUE",
        help="override an EnvConfig field for evaluation (TOML literal), repeatable",
    )
    parser.add_argument(
        "--object",
        dest="obj",
        metavar="OBJECT",
        help=f"Table 2 mode: the object of every episode, {', '.join(OBJECTS)} or a mesh file (.obj, .stl, .ply, "
        "...; metres) instead of the training run's objects",
    )
    parser.add_argument(
        "--phase",
        choices=PHASES,
        default="final",
        help="Table 2 mode: the curriculum's last stage, the whole task (final, default) or the phase of "
        "the checkpoint's last trained epoch (trained)",
    )
    parser.add_argument("--can-squeeze", action="store_true", help="run the can-squeeze study instead of Table 2")
    parser.add_argument(
        "--levels",
        type=int_at_least(2),
        default=11,
        help="can squeeze: trigger levels, evenly spaced in [0, 1] (default: %(default)s)",
    )
    parser.add_argument(
        "--settle-steps",
        type=int_at_least(0),
        default=30,
        help="can squeeze: decisions skipped per episode (default: %(default)s)",
    )
    parser.add_argument(
        "--video",
        choices=VIDEO_FORMATS,
        help="render the first episode of env 0 (can squeeze: of the top level) to <mode>_<checkpoint>_video.gif|mp4",
    )
    parser.add_argument(
        "--keyframes",
        type=int_at_least(0),
        default=4,
        help="with --video: PNG frames of that episode (default: %(default)s)",
    )
    parser.add_argument("--out", help="output directory (default: <run dir>/eval)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose(parser)
    args = parser.parse_args(argv)
    try:
        if any(not o.startswith("env.") for o in args.overrides):
            raise ConfigError("evaluation overrides must be env.KEY=VALUE")
        env_overrides = parse_overrides(args.overrides).get("env", {})
        if args.obj is not None:
            if args.can_squeeze:
                raise ConfigError("--object is for Table 2 mode; the can squeeze always uses the can")
            env_overrides = merged_tables(object_overrides(args.obj), env_overrides)
        env_config(EnvConfig(), env_overrides)  # a bad key or value fails before any work
        out = _out_dir(args)
        quiet_warp(args.verbose)
        mode = "can_squeeze" if args.can_squeeze else "table2"
        checkpoint = find_checkpoint(args.checkpoint)
        video = out / f"{mode}_{checkpoint.stem}_video.{args.video}" if args.video else None
        common = {
            "device": args.device,
            "seed": args.seed,
            "deterministic": not args.stochastic,
            "env_overrides": env_overrides,
            "progress": not args.no_progress,
            "video": video,
            "keyframes": args.keyframes if video is not None else 0,
        }
        if args.can_squeeze:
            levels = torch.linspace(0.0, 1.0, args.levels).tolist()
            result = can_squeeze(
                args.checkpoint,
                args.episodes or 64,
                levels=levels,
                settle_steps=args.settle_steps,
                num_envs=args.num_envs,
                **common,
            )
        else:
            result = evaluate(
                args.checkpoint, args.episodes or 1000, num_envs=args.num_envs, phase=args.phase, **common
            )
        stem = f"{mode}_epoch{result['epoch']:06d}"
        js = write_json(out / f"{stem}.json", result)
        if args.can_squeeze:
            png = can_squeeze_figure(
                torch.tensor(result["trigger"]),
                torch.tensor(result["grip_kgf"]),
                out / f"{stem}.png",
                r=result["pearson_r"],
                f_max=result["f_max_kgf"],
            )
            print(
                f"can squeeze: r = {result['pearson_r']:.3f} over {result['points']} points of "
                f"{result['episodes']} episodes, {sum(result['dropped_per_level'])} dropped the can "
                f"(paper {result['paper_r']}); {js}, {png}"
            )
        else:
            table = markdown_table(result)
            atomic_write(out / f"{stem}.md", table)
            print(table + f"\n{js}")
        if result["rendered"]:
            print("rendered: " + ", ".join(result["rendered"]))
    except (ConfigError, RunError, ImportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
