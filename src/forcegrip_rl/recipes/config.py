"""The training recipe's configuration: one typed dataclass per group (env, model, ppo, run).

A recipe file is TOML with one table per group; every key is optional and overrides the default::

    [env]                      # forcegrip_rl.envs.EnvConfig fields, passed through
    curriculum = "C1"
    [ppo]
    lr = 3e-4
    [run]
    name = "c1"

Command-line overrides use dotted keys and TOML literals (bare words are strings):
``--set ppo.lr=3e-4 --set env.curriculum=C3 --set model.trunk_widths=[512,256]``.
Unknown groups or keys and ill-typed or out-of-range values (NaN anywhere, infinite PPO numbers)
raise :class:`ConfigError`, naming the valid keys. The ``env`` group belongs to the environment
package: when that package is importable it is checked against ``forcegrip_rl.envs.EnvConfig`` and
every part of the env that needs no simulator is built from it (:func:`check_env_parts`: the
``SimConfig`` with its hand and object, the transforms' settings, the curriculum), so a bad value
fails when the config is read, ``--print-config`` included; otherwise it is passed through.
:func:`resume_conflicts` names what a resumed run may not change.

``ppo.num_envs`` and ``ppo.rollout_steps`` default to 0, meaning "pick for the device":
:func:`resolve_device_defaults` turns them into few envs and short rollouts on CPU and thousands
of envs on CUDA.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import tomllib
import torch

from forcegrip_rl.curriculum import first_moved_boundary
from forcegrip_rl.models import ModelConfig

__all__ = [
    "DEVICE_DEFAULTS",
    "ConfigError",
    "PPOConfig",
    "RecipeConfig",
    "RunConfig",
    "apply_overrides",
    "check_env_parts",
    "config_from_dict",
    "config_to_dict",
    "dump_toml",
    "env_config_class",
    "load_config",
    "resolve_device",
    "resolve_device_defaults",
    "resume_conflicts",
    "validate_env",
]


class ConfigError(ValueError):
    """A recipe file or override names an unknown key or carries a bad value."""


@dataclass
class PPOConfig:
    """PPO batch geometry and optimisation (paper's supplement unpublished; defaults follow common
    PPO practice, ML-Agents where ForceGrip's Unity setup suggests it)."""

    num_envs: int = 0
    """Parallel environments; 0 = device default (see ``DEVICE_DEFAULTS``)."""
    rollout_steps: int = 0
    """Decisions per env per epoch (1 decision = 1/30 s); 0 = device default."""
    update_epochs: int = 5
    """Passes over each rollout batch."""
    num_minibatches: int = 4
    """Minibatches per pass; minibatch size = num_envs * rollout_steps / num_minibatches."""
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

    def __post_init__(self) -> None:
        _check(self.num_envs >= 0 and self.rollout_steps >= 0, "ppo.num_envs and ppo.rollout_steps must be >= 0")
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
            bool(self.name) and "/" not in self.name,
            f"run.name must be a non-empty name without '/', got {self.name!r}",
        )
        _check(
            self.device == "auto" or self.device.split(":")[0] in ("cpu", "cuda"),
            f"run.device must be auto, cpu, cuda or cuda:N, got {self.device!r}",
        )


@dataclass
class RecipeConfig:
    """Everything ``train()`` needs. ``env`` holds ``forcegrip_rl.envs.EnvConfig`` keyword arguments."""

    env: dict[str, Any] = field(default_factory=dict)
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    run: RunConfig = field(default_factory=RunConfig)


GROUPS: dict[str, type] = {"model": ModelConfig, "ppo": PPOConfig, "run": RunConfig}
DEVICE_DEFAULTS: dict[str, dict[str, int]] = {
    "cpu": {"num_envs": 8, "rollout_steps": 32, "epochs": 30},
    "cuda": {"num_envs": 4096, "rollout_steps": 32, "epochs": 2400},
}
"""Values that ``ppo.num_envs``, ``ppo.rollout_steps`` and ``run.epochs`` = 0 resolve to, per device type."""


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def env_config_class() -> type | None:
    """``forcegrip_rl.envs.EnvConfig`` if the env package is installed, else None."""
    try:
        module = importlib.import_module("forcegrip_rl.envs")
    except ModuleNotFoundError as err:
        if err.name == "forcegrip_rl.envs":
            return None
        raise
    return getattr(module, "EnvConfig", None)


# ---------------------------------------------------------------- typed values
def _coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` checked against (and, for lists -> tuples and ints -> floats, converted to) ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key} must be one of {list(args)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _coerce(value, option, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key} must be {tp}, got {value!r}")
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{key} must be None, got {value!r}")
        return None
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            items = [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
        elif origin is tuple and args:
            if len(value) != len(args):
                raise ConfigError(f"{key} must have {len(args)} items, got {value!r}")
            items = [_coerce(v, t, f"{key}[{i}]") for i, (v, t) in enumerate(zip(value, args, strict=True))]
        else:
            items = [_coerce(v, args[0] if args else Any, f"{key}[{i}]") for i, v in enumerate(value)]
        return origin(items)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key} must be a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    return value  # a type this loader does not know (env-owned): the dataclass checks it


def _build(cls: type, values: Mapping[str, Any], group: str) -> Any:
    """``cls(**values)`` with unknown keys, types and ``__post_init__`` errors as ConfigError."""
    hints = typing.get_type_hints(cls)
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(f'{group}.{k}' for k in unknown)}; valid {group} keys: {', '.join(valid)}"
        )
    kwargs = {k: _coerce(v, hints[k], f"{group}.{k}") for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"bad {group} value: {err}") from err


def validate_env(env: Mapping[str, Any]) -> dict[str, Any]:
    """Check the env group against ``EnvConfig`` and build the parts of the env that need no
    simulator (:func:`check_env_parts`), when the env package is installed; returns the coerced kwargs."""
    cls = env_config_class()
    if cls is None:
        return dict(env)
    built = _build(cls, env, "env")
    check_env_parts(built)
    return {k: getattr(built, k) for k in env}


SIM_RESERVED = ("num_worlds", "device", "seed")
"""``SimConfig`` fields the recipe sets itself (``ppo.num_envs``, ``run.device``, ``run.seed``)."""


def check_env_parts(env: Any) -> None:
    """Build, from an ``EnvConfig``, what ``make_env`` builds before any simulator exists, so that
    every bad value fails here (``--print-config`` included) and not minutes later: the
    ``SimConfig`` with its ``HandConfig`` and ``ObjectConfig`` (keys, types and their own checks),
    the trigger, wrist, force-reward and flat-observation transforms and the curriculum (with
    stand-ins for the transforms it switches)."""
    from forcegrip_rl.curriculum import Curriculum
    from forcegrip_rl.sim import HandConfig, ObjectConfig, SimConfig
    from forcegrip_rl.transforms import FlatObservation, ForceReward, TriggerSignal, WristMotion

    sim = dict(env.sim)
    reserved = [k for k in SIM_RESERVED if k in sim]
    _check(not reserved, f"env.sim must not set {', '.join(reserved)} (ppo.num_envs, run.device, run.seed set them)")
    for name, cls in (("hand", HandConfig), ("object", ObjectConfig)):
        part = sim.get(name, {})
        _check(isinstance(part, Mapping), f"env.sim.{name} must be a table of {cls.__name__} keys, got {part!r}")
        sim[name] = _build(cls, part, f"env.sim.{name}")
    sim_cfg = _build(SimConfig, sim, "env.sim")
    try:
        TriggerSignal(
            sim_cfg.decision_dt,
            freq_range=env.trigger_freq_range,
            amp_range=env.trigger_amp_range,
            offset_range=env.trigger_offset_range,
            noise_std=env.trigger_noise_std,
            noise_clip=env.trigger_noise_clip,
        )
        WristMotion(max_lin_acc=env.wrist_max_lin_acc, max_ang_acc_deg=env.wrist_max_ang_acc_deg)
        ForceReward(env.f_max, env.force_reward_coef)
        FlatObservation(env.flat_frame)
        Curriculum(env.curriculum, SimpleNamespace(), SimpleNamespace(), env.schedule)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"bad env value: {err}") from err


# ---------------------------------------------------------------- dict <-> config
def config_from_dict(d: Mapping[str, Any]) -> RecipeConfig:
    """A :class:`RecipeConfig` from ``{"env": {...}, "model": {...}, "ppo": {...}, "run": {...}}``."""
    unknown = sorted(set(d) - {"env", *GROUPS})
    if unknown:
        raise ConfigError(f"unknown group(s) {', '.join(unknown)}; valid groups: env, {', '.join(GROUPS)}")
    for group, values in d.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"[{group}] must be a table of keys, got {values!r}")
    groups = {g: _build(cls, d.get(g, {}), g) for g, cls in GROUPS.items()}
    return RecipeConfig(env=validate_env(d.get("env", {})), **groups)


def _plain(v: Any) -> Any:
    """Nested mappings as dicts, tuples as lists."""
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def config_to_dict(cfg: RecipeConfig) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) that :func:`config_from_dict` turns back into ``cfg``."""
    return _plain(dataclasses.asdict(cfg))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table, e.g. env.sim = {hold_time = 1.0}
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ConfigError(f"cannot write {v!r} to TOML")


def dump_toml(cfg: RecipeConfig) -> str:
    """``cfg`` as a complete recipe file (``load_config`` of it gives ``cfg`` back)."""
    lines = []
    for group, values in config_to_dict(cfg).items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines.append("")
    return "\n".join(lines)


def _parse_literal(text: str) -> Any:
    """A TOML literal (``3e-4``, ``true``, ``[1, 2]``, ``"C1"``); anything else is the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(cfg: RecipeConfig, overrides: Sequence[str]) -> RecipeConfig:
    """``cfg`` with ``group.key=value`` overrides applied (values are TOML literals)."""
    d = config_to_dict(cfg)
    for item in overrides:
        key, sep, text = item.partition("=")
        group, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"override {item!r} must look like group.key=value, e.g. ppo.lr=3e-4")
        if group not in d:
            raise ConfigError(f"unknown group {group!r} in override {item!r}; valid groups: {', '.join(d)}")
        d[group][name] = _parse_literal(text.strip())
    return config_from_dict(d)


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
    env_cls = env_config_class()
    defaults = {f.name: f.default for f in dataclasses.fields(env_cls)} if env_cls else {}
    a, b = config_to_dict(saved), config_to_dict(cfg)
    pairs = {f"model.{k}": (v, b["model"][k]) for k, v in a["model"].items()}
    for k in RESUME_FIXED_ENV:
        pairs[f"env.{k}"] = tuple(_plain(c["env"].get(k, defaults.get(k))) for c in (a, b))
    pairs["run.seed"] = (a["run"]["seed"], b["run"]["seed"])
    conflicts = [f"{k} ({old!r} -> {new!r})" for k, (old, new) in pairs.items() if old != new]
    old, new = (_plain(c["env"].get("schedule", defaults.get("schedule"))) for c in (a, b))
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
    """``cfg`` with ``ppo.num_envs``/``ppo.rollout_steps``/``run.epochs`` = 0 replaced by ``DEVICE_DEFAULTS``."""
    defaults = DEVICE_DEFAULTS["cuda" if device.type == "cuda" else "cpu"]
    ppo = dataclasses.replace(
        cfg.ppo,
        num_envs=cfg.ppo.num_envs or defaults["num_envs"],
        rollout_steps=cfg.ppo.rollout_steps or defaults["rollout_steps"],
    )
    run = dataclasses.replace(cfg.run, epochs=cfg.run.epochs or defaults["epochs"])
    batch = ppo.num_envs * ppo.rollout_steps
    if batch % ppo.num_minibatches:
        raise ConfigError(
            f"ppo.num_envs * ppo.rollout_steps = {batch} is not divisible by "
            f"ppo.num_minibatches = {ppo.num_minibatches}"
        )
    return dataclasses.replace(cfg, ppo=ppo, run=run)
