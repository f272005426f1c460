"""The training recipe's configuration: one typed dataclass per group (env, model, ppo, run).

A recipe file is TOML with one table per group; every key is optional and overrides the default::

    [env]                      # forcegrip_rl.envs.EnvConfig
    curriculum = "C1"
    num_envs = 4096
    [env.sim]                  # forcegrip_rl.sim.PhysicsConfig (its own groups: hand, object)
    hold_time = 0.5
    [ppo]
    lr = 3e-4
    [run]
    name = "c1"

Command-line overrides use dotted keys and TOML literals (bare words are strings):
``--set ppo.lr=3e-4 --set env.curriculum=C3 --set env.sim.hand.drive_kd=0.2
--set model.trunk_widths=[512,256]``; a table value (``env.sim={hold_time=1.0}``) sets the keys it
names. Every group is read by the one loader of :mod:`forcegrip_rl.config_loader`: unknown groups or
keys and ill-typed or out-of-range values (NaN anywhere, infinite PPO numbers) raise
:class:`ConfigError` in one line, naming the valid keys; then every part of the env that needs no
simulator is built (:func:`forcegrip_rl.envs.check_env_config`), so a bad value fails when the config
is read, ``--print-config`` included. :func:`resume_conflicts` names what a resumed run may not change.

``env.num_envs``, ``ppo.rollout_steps`` and ``run.epochs`` default to 0, meaning "pick for the
device": :func:`resolve_device_defaults` turns them into few envs and short rollouts on CPU and
thousands of envs on CUDA. ``ppo.num_envs``, where that setting used to live, is still read (a
deprecated alias of ``env.num_envs``; see docs/choices.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch

from forcegrip_rl.config_loader import ConfigError, from_dict, to_dict
from forcegrip_rl.curriculum import first_moved_boundary
from forcegrip_rl.envs import EnvConfig, check_env_config
from forcegrip_rl.models import ModelConfig
from forcegrip_rl.runs.output import notice

__all__ = [
    "DEVICE_DEFAULTS",
    "ConfigError",
    "PPOConfig",
    "RecipeConfig",
    "RunConfig",
    "apply_overrides",
    "check_env",
    "config_from_dict",
    "config_to_dict",
    "dump_toml",
    "load_config",
    "parse_overrides",
    "resolve_device",
    "resolve_device_defaults",
    "resume_conflicts",
]


@dataclass
class PPOConfig:
    """PPO batch geometry and optimisation (paper's supplement unpublished; defaults follow common
    PPO practice, ML-Agents where ForceGrip's Unity setup suggests it)."""

    rollout_steps: int = 0
    """Decisions per env per epoch (1 decision = 1/30 s); 0 = device default."""
    update_epochs: int = 5
    """Passes over each rollout batch."""
    num_minibatches: int = 4
    """Minibatches per pass; minibatch size = env.num_envs * rollout_steps / num_minibatches."""
    gamma: float = 0.99
    """Discount per decision (horizon ~100 decisions = 3.3 s, about one 90-decision episode)."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_epsilon: float = 0.2
    """PPO ratio clipping threshold."""
    clip_value: float = 0.0
    """Value-loss clipping threshold around the rollout's value estimate; 0 = off."""
    entropy_coeff: float = 0.005
    """Entropy bonus weight (Monte-Carlo entropy of the TanhNormal)."""
    critic_coeff: float = 0.5
    """Value loss weight in the total loss."""
    loss_critic_type: Literal["l1", "l2", "smooth_l1"] = "l2"
    """Value loss function."""
    normalize_advantage: bool = True
    """Standardize advantages per minibatch."""
    lr: float = 3e-4
    """Adam learning rate at epoch 0."""
    lr_schedule: Literal["constant", "linear", "cosine", "adaptive"] = "adaptive"
    """Learning rate: constant, linear decay to 0 or cosine decay to 0 over ``run.epochs`` (a plan
    that depends on the run's planned length), or "adaptive": after every gradient step the rate is
    divided by 1.5 when the approximate KL exceeds 2 x ``desired_kl`` and multiplied by 1.5 below
    ``desired_kl`` / 2, within [``lr_min``, ``lr_max``] (rsl_rl's rule; independent of where a time
    slice ends, and kept across resumes)."""
    desired_kl: float = 0.01
    """Target KL per gradient step of the adaptive learning rate."""
    lr_min: float = 1e-5
    """Lower bound of the adaptive learning rate."""
    lr_max: float = 1e-2
    """Upper bound of the adaptive learning rate."""
    normalize_value: bool = True
    """Critic predicts value targets normalized by their running mean and std (the agent's
    ``value_normalizer``); GAE runs on de-normalized values. Off: raw returns."""
    adam_eps: float = 1e-8
    """Adam epsilon."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip, applied to the actor's and the critic's gradients separately (so a large
    value loss cannot shrink the actor's step)."""
    fused_adam: bool = True
    """Adam as torch's fused kernel (the same update rule, one kernel per step instead of a loop of
    small ones); False: torch's default implementation (foreach on CUDA, a per-tensor loop on the
    CPU). A resume takes this setting, whatever the checkpoint's Adam ran."""

    def __post_init__(self) -> None:
        _check(self.rollout_steps >= 0, "ppo.rollout_steps must be >= 0")
        _check(
            self.update_epochs >= 1 and self.num_minibatches >= 1,
            "ppo.update_epochs and ppo.num_minibatches must be >= 1",
        )
        _check(
            0.0 < self.gamma <= 1.0 and 0.0 <= self.gae_lambda <= 1.0,
            "ppo.gamma must be in (0, 1], ppo.gae_lambda in [0, 1]",
        )
        _check(self.clip_epsilon > 0 and self.clip_value >= 0, "ppo.clip_epsilon must be > 0, ppo.clip_value >= 0")
        _check(
            self.entropy_coeff >= 0 and self.critic_coeff >= 0, "ppo.entropy_coeff and ppo.critic_coeff must be >= 0"
        )
        _check(
            self.lr > 0 and self.adam_eps > 0 and self.max_grad_norm > 0,
            "ppo.lr, ppo.adam_eps and ppo.max_grad_norm must be > 0",
        )
        _check(
            self.desired_kl > 0 and 0 < self.lr_min <= self.lr_max,
            "ppo.desired_kl must be > 0 and 0 < ppo.lr_min <= ppo.lr_max",
        )
        values = {f"ppo.{f.name}": getattr(self, f.name) for f in dataclasses.fields(self)}
        infinite = [k for k, v in values.items() if isinstance(v, float) and math.isinf(v)]
        _check(not infinite, f"{', '.join(infinite)} must be finite")


@dataclass
class RunConfig:
    """Bookkeeping: length, seed, device, output, logging."""

    name: str = "c1"
    """Run name; outputs go to ``<root>/<name>/`` (a resumed run stays in the directory it was
    resumed in, and its saved ``root`` and ``name`` follow that directory)."""
    root: str = "runs"
    """Directory holding run directories."""
    epochs: int = 0
    """PPO epochs (one rollout + update each); 0 = device default (``DEVICE_DEFAULTS``: 2400 on a
    GPU, the paper's C1 being 1200 P1 + 400 P2 + ~800 P3; a short 30-epoch run on the CPU)."""
    seed: int = 0
    """Seed of python, numpy, torch and the env."""
    device: str = "auto"
    """Torch device: auto (cuda if available), cpu, cuda or cuda:N; env and networks share it."""
    checkpoint_every: int = 50
    """Checkpoint period [epochs]."""
    reset_every: int = 500
    """Period [epochs] of a reset of every env (besides the first epoch of a process). Checkpoints
    hold no simulator state, so a checkpoint at a multiple of this resumes bit-exactly; any other
    resumes from a fresh reset (a valid, not bit-identical continuation; see
    ``forcegrip_rl.recipes.ppo``). Rare by default: a reset restarts every episode in flight, and
    with resets every 50 epochs the first GPU C1 run's training ESR dipped by up to 15 points at each
    (recovering over about 5 epochs)."""
    stagger_episodes: bool = True
    """After each reset of every env, start each env's episode clock (``step_count``) at a random decision
    in [0, ``env.episode_length``), so that its first episode is cut short by the time limit at a random
    point (truncation: it bootstraps) and the envs' episodes end spread over the epochs instead of in
    waves. Without it every env restarts at once, and the epochs after a reset see first only the early
    failures end (the C1 chain's resumes, 2026-12-21: training ESR 0.0 at epoch 237, 0.99 two epochs later),
    and each rollout holds every env at the same point of its episode. Drawn from ``run.seed``, the epoch
    and the rank, so an exact resume stays exact. Evaluation never staggers. The log's episode stats in
    the first ``env.episode_length`` decisions after such a reset count the shortened first episodes as
    time-limit ends of full length: the training ESR reads a little high there (for about three epochs at
    90-decision episodes and 32-decision rollouts), where without staggering it read far low."""
    wandb: Literal["offline", "online", "disabled"] = "offline"
    """Weights & Biases mode; files live under ``<run dir>/wandb``."""
    wandb_project: str = "forcegrip"
    """Weights & Biases project."""
    progress: bool = True
    """Show a tqdm progress bar."""
    checkpoint_optimizer: bool = True
    """Keep Adam's state in checkpoints. False makes them about a third of the size (weights,
    normalizers, curriculum, counters, RNG streams: small enough to commit or carry between
    machines); a resume from one restarts Adam's moments, so it is not bit-exact."""
    tf32: bool = True
    """TF32 tensor-core matmuls on CUDA (``torch.backends.cuda.matmul.allow_tf32``; cuDNN
    convolutions already run in TF32 by PyTorch's default). False: full-FP32 matmuls. Set for the
    whole process (the in-training P1 gate evaluates with it too); a run resumed from a checkpoint
    saved before this setting existed takes the default, so it switches to TF32 matmuls."""
    p1_gate_episodes: int = 8
    """Can-squeeze episodes per trigger level (11 levels) evaluated when P1 ends (curricula whose
    first stage is P1 alone); r goes to ``<run>/p1_gate.json``. 0 = off."""

    def __post_init__(self) -> None:
        _check(
            self.epochs >= 0 and self.checkpoint_every >= 1 and self.reset_every >= 1,
            "run.epochs must be >= 0, run.checkpoint_every and run.reset_every >= 1",
        )
        _check(self.p1_gate_episodes >= 0, "run.p1_gate_episodes must be >= 0")
        _check(
            bool(self.name) and "/" not in self.name and self.name not in (".", ".."),
            f"run.name must be a non-empty folder name without '/' (not . or ..), got {self.name!r}",
        )
        _check(0 <= self.seed < 2**32, f"run.seed must be in [0, 2**32), got {self.seed}")
        _check(
            self.device == "auto" or self.device.split(":")[0] in ("cpu", "cuda"),
            f"run.device must be auto, cpu, cuda or cuda:N, got {self.device!r}",
        )


@dataclass
class RecipeConfig:
    """Everything ``train()`` needs."""

    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment: worlds, trigger, wrist, rewards, episode, curriculum, physics."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network sizes."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO batch geometry and optimisation."""
    run: RunConfig = field(default_factory=RunConfig)
    """Length, seed, device, output, logging."""


GROUPS = tuple(f.name for f in dataclasses.fields(RecipeConfig))
"""The recipe's groups: env, model, ppo, run."""
DEVICE_DEFAULTS: dict[str, dict[str, int]] = {
    "cpu": {"num_envs": 8, "rollout_steps": 32, "epochs": 30},
    "cuda": {"num_envs": 4096, "rollout_steps": 32, "epochs": 2400},
}
"""Values that ``env.num_envs``, ``ppo.rollout_steps`` and ``run.epochs`` = 0 resolve to, per device type."""


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


# ---------------------------------------------------------------- dict <-> config
def _migrate(d: Mapping[str, Any], notify: bool) -> dict[str, Any]:
    """``d`` with the deprecated ``ppo.num_envs`` moved to ``env.num_envs`` (a saved config of an
    older checkpoint, an old recipe file or override); ``notify``: say so."""
    ppo = d.get("ppo")
    if not isinstance(ppo, Mapping) or "num_envs" not in ppo:
        return dict(d)
    env = d.get("env", {})
    env = dict(env) if isinstance(env, Mapping) else env
    legacy, ppo = ppo["num_envs"], {k: v for k, v in ppo.items() if k != "num_envs"}
    if isinstance(env, dict):
        current = env.get("num_envs", 0)
        if current not in (0, legacy) and legacy != 0:
            raise ConfigError(f"ppo.num_envs = {legacy!r} and env.num_envs = {current!r}: set env.num_envs only")
        if legacy != 0:
            env["num_envs"] = legacy
    if notify:
        notice("ppo.num_envs is deprecated: read as env.num_envs")
    return {**d, "env": env, "ppo": ppo}


def config_from_dict(
    d: Mapping[str, Any], base: RecipeConfig | None = None, *, notify_deprecated: bool = True
) -> RecipeConfig:
    """A :class:`RecipeConfig` from ``{"env": {...}, "model": {...}, "ppo": {...}, "run": {...}}``
    (on top of ``base`` when given: only the keys named change), its env checked by building every
    part that needs no simulator. A checkpoint's saved config is read with ``notify_deprecated=False``
    (its ``ppo.num_envs`` becomes ``env.num_envs`` silently)."""
    unknown = sorted(set(d) - set(GROUPS))
    if unknown:
        raise ConfigError(f"unknown group(s) {', '.join(unknown)}; valid groups: {', '.join(GROUPS)}")
    for group, values in d.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"[{group}] must be a table of keys, got {values!r}")
    d = _migrate(d, notify_deprecated)
    base = base or RecipeConfig()
    groups = {g: from_dict(type(getattr(base, g)), d.get(g, {}), g, getattr(base, g)) for g in GROUPS}
    check_env(groups["env"])
    return RecipeConfig(**groups)


def check_env(env: EnvConfig) -> EnvConfig:
    """``env`` after building every part of the env that needs no simulator
    (:func:`forcegrip_rl.envs.check_env_config`); their errors as one-line ConfigErrors."""
    try:
        check_env_config(env)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"bad env value: {' '.join(str(err).split())}") from err
    return env


def config_to_dict(cfg: RecipeConfig) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) that :func:`config_from_dict` turns back into ``cfg``.
    A ConfigError for a value no table can carry (e.g. a mesh given in memory, not as ``mesh_file``)."""
    try:
        return to_dict(cfg)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def merged_tables(*tables: Mapping[str, Any]) -> dict[str, Any]:
    """``tables`` merged left to right, nested tables key by key (a later value wins)."""
    out: dict[str, Any] = {}
    for table in tables:
        for key, value in table.items():
            _set(out, key, value)
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} to TOML")


def _toml_tables(name: str, values: Mapping[str, Any]) -> list[str]:
    """``[name]`` with its plain keys (None values left out: TOML has no null, and they are the
    defaults), then its sub-tables ``[name.key]``."""
    lines = [f"[{name}]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in values.items() if v is not None and not isinstance(v, Mapping)]
    lines.append("")
    for k, v in values.items():
        if isinstance(v, Mapping):
            lines += _toml_tables(f"{name}.{k}", v)
    return lines


def dump_toml(cfg: RecipeConfig) -> str:
    """``cfg`` as a complete recipe file (``load_config`` of it gives ``cfg`` back)."""
    lines = []
    for group, values in config_to_dict(cfg).items():
        lines += _toml_tables(group, values)
    return "\n".join(lines)


def _parse_literal(text: str) -> Any:
    """A TOML literal (``3e-4``, ``true``, ``[1, 2]``, ``"C1"``); anything else is the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(cfg: RecipeConfig, overrides: Sequence[str]) -> RecipeConfig:
    """``cfg`` with ``group.key[.subkey...]=value`` overrides applied (values are TOML literals)."""
    return config_from_dict(parse_overrides(overrides), cfg)


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``group.key[.subkey...]=value`` overrides as the nested table they set (``{"env": {"sim":
    {"hold_time": 1.0}}}``), for :func:`config_from_dict` or a group's own ``from_dict``."""
    table: dict[str, Any] = {}
    for item in overrides:
        key, sep, text = item.partition("=")
        path = key.strip().split(".")
        if not sep or len(path) < 2 or not all(path):
            raise ConfigError(f"override {item!r} must look like group.key=value, e.g. ppo.lr=3e-4")
        if path[0] not in GROUPS:
            raise ConfigError(f"unknown group {path[0]!r} in override {item!r}; valid groups: {', '.join(GROUPS)}")
        node = table
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r} sets a key inside {part!r}, which an earlier override set whole")
        _set(node, path[-1], _parse_literal(text.strip()))
    return table


def _set(node: dict[str, Any], key: str, value: Any) -> None:
    """``node[key] = value``, a table value merged key by key into a table already there."""
    if isinstance(value, Mapping) and isinstance(node.get(key), dict):
        for k, v in value.items():
            _set(node[key], k, v)
    else:
        node[key] = dict(value) if isinstance(value, Mapping) else value


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> RecipeConfig:
    """Defaults, then the TOML recipe at ``path`` (if any), then ``overrides``."""
    d: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"recipe file {path} {'is a directory' if path.is_dir() else 'does not exist'}")
        try:
            d = tomllib.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise ConfigError(f"recipe file {path} is not a text (UTF-8 TOML) file") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"recipe file {path} is not valid TOML: {err}") from err
        except OSError as err:
            raise ConfigError(f"cannot read recipe file {path}: {err.strerror or err}") from err
    return apply_overrides(config_from_dict(d), overrides)


# ---------------------------------------------------------------- resume
RESUME_FIXED_ENV = ("curriculum", "trigger_history")
"""Env settings a run keeps for its lifetime: the curriculum's stages depend on the first, the
observation size (so the network) on the last. ``env.schedule`` may change where the past stays
as trained (see :func:`resume_conflicts`)."""


def resume_conflicts(saved: RecipeConfig, cfg: RecipeConfig, epoch: int | None = None) -> list[str]:
    """What ``cfg`` changes of a run's ``saved`` config that a resumed run cannot change, as
    ``"key (old -> new)"``: any ``model`` setting (the checkpoint holds that network),
    ``RESUME_FIXED_ENV``, ``run.seed`` (it only seeds the start), and an ``env.schedule`` that
    moves a stage boundary lying before the resume ``epoch`` (a phase still to come, or the one under
    way, may be lengthened or shortened; None: any change). Everything else may change
    (``run.epochs``, ``ppo.lr``, ``env.sim``, ...) and takes effect from the resume epoch."""
    a, b = config_to_dict(saved), config_to_dict(cfg)
    pairs = {f"model.{k}": (v, b["model"][k]) for k, v in a["model"].items()}
    pairs |= {f"env.{k}": (a["env"][k], b["env"][k]) for k in RESUME_FIXED_ENV}
    pairs["run.seed"] = (a["run"]["seed"], b["run"]["seed"])
    conflicts = [f"{k} ({old!r} -> {new!r})" for k, (old, new) in pairs.items() if old != new]
    old, new = a["env"]["schedule"], b["env"]["schedule"]
    moved = first_moved_boundary(old, new)
    if moved is not None and (epoch is None or moved < epoch):
        conflicts.append(f"env.schedule ({old!r} -> {new!r}: moves a stage boundary before epoch {epoch})")
    return conflicts


# ---------------------------------------------------------------- device defaults
def resolve_device(name: str) -> torch.device:
    """``run.device`` as a torch device (``auto`` = cuda when available)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise ConfigError(f"device {name!r} is not a device (auto, cpu, cuda or cuda:N): {err}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"run.device={name!r} but CUDA is not available")
    return device


def resolve_device_defaults(cfg: RecipeConfig, device: torch.device) -> RecipeConfig:
    """``cfg`` with ``env.num_envs``/``ppo.rollout_steps``/``run.epochs`` = 0 replaced by ``DEVICE_DEFAULTS``."""
    defaults = DEVICE_DEFAULTS["cuda" if device.type == "cuda" else "cpu"]
    env = dataclasses.replace(cfg.env, num_envs=cfg.env.num_envs or defaults["num_envs"])
    ppo = dataclasses.replace(cfg.ppo, rollout_steps=cfg.ppo.rollout_steps or defaults["rollout_steps"])
    run = dataclasses.replace(cfg.run, epochs=cfg.run.epochs or defaults["epochs"])
    batch = env.num_envs * ppo.rollout_steps
    if batch % ppo.num_minibatches:
        raise ConfigError(
            f"env.num_envs * ppo.rollout_steps = {batch} is not divisible by "
            f"ppo.num_minibatches = {ppo.num_minibatches}"
        )
    return dataclasses.replace(cfg, env=env, ppo=ppo, run=run)
