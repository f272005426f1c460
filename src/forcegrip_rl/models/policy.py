"""ForceGrip actor-critic: observation normalizer, Gaussian policy and value network.

Data flow of one decision (all TensorDict keys are batch-first, any batch shape)::

    ("obs","hand"|"object"|"task")  --ObsNormalizer-->  ("obs_norm","hand"|"object"|"task")
    ("obs_norm",*), ("obs","gvs"), ("obs","lvs")  --actor-->  "loc", "scale", "action", "action_log_prob"
    ("obs_norm",*), ("obs","gvs"), ("obs","lvs")  --critic-->  "state_value"

The normalizer writes separate keys, so a rollout stores the normalized inputs the policy saw and
the PPO loss replays exactly those, whenever the running statistics are updated. Actor and critic
have the same architecture (:class:`~forcegrip_rl.models.encoders.ObservationEncoder` + MLP
trunk) and separate weights. Actions are 23 values in [-1, 1] (fraction of the +-5 deg per-decision
PD-target change), drawn from a TanhNormal with a state-independent scale (scored at the action:
:class:`ActionScoredTanhNormal`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from forcegrip_rl.layout import ACTION_SIZE, GROUP_SIZES, NORMALIZED_GROUPS, OBS_KEYS
from forcegrip_rl.models.encoders import ACTIVATIONS, ObservationEncoder

__all__ = [
    "ACTION_DIM",
    "NET_IN_KEYS",
    "NORMALIZED_KEYS",
    "OBS_KEYS",
    "ActionScoredTanhNormal",
    "ForceGripAgent",
    "ModelConfig",
    "ObsNormalizer",
    "PolicyNet",
    "RunningMeanStd",
    "ValueNet",
    "ValueNormalizer",
    "format_parameter_counts",
    "make_agent",
    "parameter_counts",
]


class ActionScoredTanhNormal(TanhNormal):
    """TanhNormal whose draws are scored as the PPO loss scores them: at the action.

    TorchRL's ``TanhNormal.(r)sample_and_log_prob`` scores the exact pre-tanh draw, while
    ``ClipPPOLoss`` recomputes the log-probability from the stored action (``log_prob(action)``,
    through atanh). Once tanh saturates (a pre-tanh value past about 7.25, where float32 rounds the
    action to the clamp 1 - 1e-6) the two disagree by up to tens of nats, so the PPO ratio is wrong
    at zero parameter change: spurious clipping, an inflated KL, an adaptive learning rate driven to
    its floor. Scoring the action on both sides keeps the ratio exact (the density is then the one
    at the clamp for saturated draws, the same for old and new parameters).
    """

    def rsample_and_log_prob(self, sample_shape=()):
        sample = self.rsample(sample_shape)
        return sample, self.log_prob(sample)

    def sample_and_log_prob(self, sample_shape=()):
        sample = self.sample(sample_shape)
        return sample, self.log_prob(sample)


ACTION_DIM = ACTION_SIZE
"""Actions per decision (``forcegrip_rl.layout.ACTION_SIZE``)."""
NORMALIZED_KEYS = {name: ("obs_norm", name) for name in NORMALIZED_GROUPS}
"""Keys the :class:`ObsNormalizer` writes (the voxel grids are already in [0, 1] and stay raw)."""
NET_IN_KEYS = [
    NORMALIZED_KEYS["hand"],
    NORMALIZED_KEYS["object"],
    OBS_KEYS["gvs"],
    OBS_KEYS["lvs"],
    NORMALIZED_KEYS["task"],
]
"""Inputs of actor and critic, in the argument order of ``ObservationEncoder.forward``."""


@dataclass
class ModelConfig:
    """Network sizes (not published in the paper; these are this project's choices)."""

    hand_widths: tuple[int, ...] = (256, 128)
    """Hand-state encoder MLP widths (input 186)."""
    object_widths: tuple[int, ...] = (256, 128)
    """Object low-dim encoder MLP widths (input 141: gravity, closest-point vectors, normals)."""
    task_widths: tuple[int, ...] = (128, 128)
    """Task encoder MLP widths (input 86: contact forces, trigger history, previous action)."""
    gvs_channels: tuple[int, ...] = (16, 32)
    """Global voxel CNN channels; the last conv has stride 2."""
    gvs_features: int = 128
    """Global voxel encoder output width."""
    gvs_bf16: bool = False
    """Run the global voxel CNN's convolutions (most of the networks' multiply-adds) under bfloat16
    autocast; its output, the other layers, parameters and gradients stay float32 (and an exported
    ONNX graph is float32 throughout). A throughput lever, off until a same-seed learning check."""
    gvs_channels_last: bool = False
    """Keep the global voxel CNN's weights and activations channels-last (``torch.channels_last_3d``):
    the same function and checkpoints, another memory layout (cuDNN transposed the default one around
    every convolution: 0.33 s of a 2.0 s update at 8192 envs on an H100). A throughput lever."""
    gvs_im2col: bool = False
    """Compute the global voxel CNN's convolutions as matrix products of their 3x3x3 patches (im2col,
    channels-last) instead of cuDNN's Conv3d: the same function and checkpoints, another kernel (the
    Conv3d backward was 1.05 s and cuDNN's layout transposes 0.33 s of a 2.0 s update at 8192 envs on
    an H100). A throughput lever; excludes ``gvs_channels_last``."""
    gvs_encoder: str = "conv"
    """Encoder of the global voxel grid: "conv" (the 3D CNN of ``gvs_channels``) or "mlp" (the
    flattened 450 cells through an MLP of ``gvs_mlp_hidden`` widths, then ``gvs_features``: the same
    input at about an eighth of the CNN's multiply-adds, all in matrix products). A throughput lever
    whose effect on learning needs a same-seed curve; the CNN's levers (``gvs_bf16``,
    ``gvs_channels_last``, ``gvs_im2col``) apply to "conv" only."""
    gvs_mlp_hidden: tuple[int, ...] = (256,)
    """Hidden widths of the "mlp" global voxel encoder."""
    lvs_grid_features: int = 16
    """Embedding width of each of the 17 local voxel grids."""
    lvs_features: int = 128
    """Local voxel encoder output width."""
    trunk_widths: tuple[int, ...] = (256, 256)
    """Fusion MLP widths after the concatenated encoder features (policy and value alike)."""
    activation: str = "elu"
    """Hidden activation: one of elu, relu, silu, tanh."""
    init_log_std: float = -0.5
    """Initial log standard deviation of the pre-tanh Gaussian (state-independent, learned)."""
    min_std: float = 1e-4
    """Lower bound of the pre-tanh standard deviation."""
    obs_clip: float = 5.0
    """Normalized low-dim observations are clipped to +-obs_clip standard deviations."""
    el_off: bool = False
    """EL-off ablation: no hand/object/task encoders (voxel encoders stay)."""

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"model.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        for name in ("hand_widths", "object_widths", "task_widths", "gvs_channels", "trunk_widths"):
            widths = getattr(self, name)
            if len(widths) == 0 or any(w <= 0 for w in widths):
                raise ValueError(f"model.{name} must be a non-empty list of positive ints, got {widths!r}")
        for name in ("gvs_features", "lvs_grid_features", "lvs_features"):
            if getattr(self, name) <= 0:
                raise ValueError(f"model.{name} must be positive, got {getattr(self, name)!r}")
        if self.gvs_encoder not in ("conv", "mlp"):
            raise ValueError(f"model.gvs_encoder must be 'conv' or 'mlp', got {self.gvs_encoder!r}")
        if self.gvs_encoder == "mlp" and (self.gvs_bf16 or self.gvs_channels_last or self.gvs_im2col):
            raise ValueError("model.gvs_bf16, gvs_channels_last and gvs_im2col are levers of gvs_encoder = 'conv'")
        if any(w <= 0 for w in self.gvs_mlp_hidden):
            raise ValueError(f"model.gvs_mlp_hidden must be positive ints, got {self.gvs_mlp_hidden!r}")
        if self.gvs_channels_last and self.gvs_im2col:
            raise ValueError(
                "model.gvs_channels_last and model.gvs_im2col exclude each other (im2col is channels-last)"
            )
        if self.min_std <= 0 or self.obs_clip <= 0:
            raise ValueError("model.min_std and model.obs_clip must be positive")


class RunningMeanStd(nn.Module):
    """Running mean and variance of a feature vector (Chan et al. parallel update), float64 buffers.

    Each feature's statistics cover the samples since it first varied. A feature whose variance is
    still below ``unvaried_var`` (constant so far, as a wrist-rigid link's velocity is while the
    curriculum holds the wrist still) is only centred (std 1), and it restarts from the first batch in
    which it varies. Pooled with every constant sample before (some 10^7 by the time the wrist starts
    to move), that batch would leave the std near 0 and the normalized values at the clip for tens of
    epochs. ``eps`` is added to the variance before the square root.
    """

    def __init__(self, size: int, eps: float = 1e-6, unvaried_var: float = 1e-12):
        super().__init__()
        self.eps = eps
        self.unvaried_var = unvaried_var
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.zeros(size, dtype=torch.float64))
        """Samples each feature's statistics cover (per feature: see the class docstring)."""

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints before 2026-12-21 hold one count for all features
        key = prefix + "count"
        if key in state_dict and state_dict[key].dim() == 0:
            state_dict[key] = state_dict[key].expand(self.mean.shape).clone()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def update(self, x: torch.Tensor, reduce=None) -> None:
        """Fold a batch (..., size) into the statistics (in place). ``reduce`` (a sum over torchrun
        ranks) is applied to the batch's count, sum and sum of squares, so every rank folds in the
        global batch."""
        x = x.reshape(-1, self.mean.numel()).to(torch.float64)
        size = self.mean.numel()
        count = torch.full((1,), float(x.shape[0]), dtype=torch.float64, device=x.device)
        moments = torch.cat([count, x.sum(0), x.square().sum(0)])
        if reduce is not None:
            moments = reduce(moments)
        n = float(moments[0])
        if n == 0:
            return
        batch_mean = moments[1 : 1 + size] / n
        batch_var = (moments[1 + size :] / n - batch_mean.square()).clamp_min(0.0)
        restart = (self.var < self.unvaried_var) & (batch_var >= self.unvaried_var)
        old = torch.where(restart, 0.0, self.count)
        total = old + n
        delta = batch_mean - self.mean
        m2 = self.var * old + batch_var * n + delta.square() * old * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def std(self) -> torch.Tensor:
        """Per-feature scale (float64): sqrt(var + eps), 1 where the feature has not varied yet."""
        return torch.where(self.var < self.unvaried_var, 1.0, (self.var + self.eps).sqrt())

    def normalize(self, x: torch.Tensor, clip: float) -> torch.Tensor:
        return ((x - self.mean.to(x.dtype)) / self.std().to(x.dtype)).clamp(-clip, clip)


class ObsNormalizer(TensorDictModuleBase):
    """Normalizes the low-dim observations: in ``OBS_KEYS`` hand/object/task, out ``NORMALIZED_KEYS``.

    Statistics start at mean 0 / variance 1 and change only through :meth:`update`, which the
    trainer calls once per rollout; they are buffers, so they travel in ``state_dict()``.
    """

    def __init__(self, sizes: dict[str, int], clip: float):
        super().__init__()
        self.clip = clip
        self.sizes = dict(sizes)
        """Width of each normalized observation group (its key -> size)."""
        self.stats = nn.ModuleDict({name: RunningMeanStd(size) for name, size in sizes.items()})
        self.in_keys = [OBS_KEYS[name] for name in sizes]
        self.out_keys = [NORMALIZED_KEYS[name] for name in sizes]

    @torch.no_grad()
    def update(self, td: TensorDictBase, reduce=None) -> None:
        """Fold the raw observations of ``td`` (any batch shape) into the running statistics
        (``reduce``: see :meth:`RunningMeanStd.update`)."""
        for name, rms in self.stats.items():
            rms.update(td.get(OBS_KEYS[name]), reduce)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        for name, rms in self.stats.items():
            td.set(NORMALIZED_KEYS[name], rms.normalize(td.get(OBS_KEYS[name]), self.clip))
        return td


class ValueNormalizer(nn.Module):
    """Running statistics of the value targets (returns): the critic predicts in their normalized
    units, so the value loss has the same scale whatever the returns' size. Buffers, in ``state_dict()``."""

    def __init__(self):
        super().__init__()
        self.stats = RunningMeanStd(1)

    @torch.no_grad()
    def update(self, value_target: torch.Tensor, reduce=None) -> None:
        """Fold the value targets (..., 1) of a rollout into the statistics (``reduce``: torchrun sum)."""
        self.stats.update(value_target, reduce)

    def _std(self, x: torch.Tensor) -> torch.Tensor:
        return self.stats.std().to(x.dtype)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.stats.mean.to(x.dtype)) / self._std(x)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self._std(x) + self.stats.mean.to(x.dtype)


class _Net(nn.Module):
    """Encoder + MLP trunk + linear head; ``forward(*NET_IN_KEYS) -> (..., out_features)``."""

    def __init__(self, cfg: ModelConfig, out_features: int, sizes: dict[str, int]):
        super().__init__()
        self.encoder = ObservationEncoder(
            sizes=sizes,
            hand_widths=cfg.hand_widths,
            object_widths=cfg.object_widths,
            task_widths=cfg.task_widths,
            gvs_channels=cfg.gvs_channels,
            gvs_features=cfg.gvs_features,
            gvs_bf16=cfg.gvs_bf16,
            gvs_channels_last=cfg.gvs_channels_last,
            gvs_im2col=cfg.gvs_im2col,
            gvs_mlp_hidden=cfg.gvs_mlp_hidden if cfg.gvs_encoder == "mlp" else None,
            lvs_grid_features=cfg.lvs_grid_features,
            lvs_features=cfg.lvs_features,
            activation=cfg.activation,
            el_off=cfg.el_off,
        )
        act = ACTIVATIONS[cfg.activation]
        self.trunk = MLP(
            in_features=self.encoder.out_features,
            out_features=cfg.trunk_widths[-1],
            num_cells=list(cfg.trunk_widths[:-1]),
            activation_class=act,
            activate_last_layer=True,
        )
        self.head = nn.Linear(cfg.trunk_widths[-1], out_features)

    def features(self, hand, obj, gvs, lvs, task) -> torch.Tensor:
        return self.trunk(self.encoder(hand, obj, gvs, lvs, task))


class PolicyNet(_Net):
    """Policy network: normalized obs -> (loc, scale) of the pre-tanh Gaussian over 23 actions."""

    def __init__(self, cfg: ModelConfig, sizes: dict[str, int] = GROUP_SIZES):
        super().__init__(cfg, ACTION_DIM, sizes)
        nn.init.orthogonal_(self.head.weight, 0.01)  # near-zero initial mean action
        nn.init.zeros_(self.head.bias)
        self.scale = AddStateIndependentNormalScale(ACTION_DIM, scale_lb=cfg.min_std, init_value=cfg.init_log_std)

    def forward(self, hand, obj, gvs, lvs, task) -> tuple[torch.Tensor, torch.Tensor]:
        return self.scale(self.head(self.features(hand, obj, gvs, lvs, task)))


class ValueNet(_Net):
    """Value network: normalized obs -> (..., 1) state value (discounted return, reward units)."""

    def __init__(self, cfg: ModelConfig, sizes: dict[str, int] = GROUP_SIZES):
        super().__init__(cfg, 1, sizes)
        nn.init.orthogonal_(self.head.weight, 1.0)
        nn.init.zeros_(self.head.bias)

    def forward(self, hand, obj, gvs, lvs, task) -> torch.Tensor:
        return self.head(self.features(hand, obj, gvs, lvs, task))


class ForceGripAgent(nn.Module):
    """Normalizer, actor and critic of one agent.

    Attributes:
        policy: ``TensorDictSequential(normalizer, actor)``: raw env observation -> action; what
            evaluation and deployment run. It returns the deterministic action (tanh of the mean)
            unless called under ``set_exploration_type(ExplorationType.RANDOM)`` (training).
        normalizer: ``policy[0]``, the :class:`ObsNormalizer` (in: raw low-dim obs; out:
            ``NORMALIZED_KEYS``).
        actor: ``policy[1]``, a ``ProbabilisticActor`` (in: ``NET_IN_KEYS``; out: ``"loc"``,
            ``"scale"``, ``"action"`` (..., 23) in [-1, 1], ``"action_log_prob"`` (...)).
        critic: ``ValueOperator`` (in: ``NET_IN_KEYS``; out: ``"state_value"`` (..., 1); in the
            units of ``value_normalizer`` when the trainer normalizes values).
    """

    def __init__(self, cfg: ModelConfig, sizes: dict[str, int] = GROUP_SIZES):
        super().__init__()
        self.cfg = cfg
        normalizer = ObsNormalizer(dict(sizes), clip=cfg.obs_clip)
        actor = ProbabilisticActor(
            TensorDictModule(PolicyNet(cfg, sizes), in_keys=NET_IN_KEYS, out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=Composite(action=Bounded(-1.0, 1.0, (ACTION_DIM,))),
            distribution_class=ActionScoredTanhNormal,
            distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
            return_log_prob=True,
        )
        self.policy = TensorDictSequential(normalizer, actor)
        self.critic = ValueOperator(ValueNet(cfg, sizes), in_keys=NET_IN_KEYS, out_keys=["state_value"])
        self.value_normalizer = ValueNormalizer()
        """Return statistics; with ``ppo.normalize_value`` the critic's ``"state_value"`` is in
        these normalized units (the trainer de-normalizes it for GAE)."""

    @property
    def normalizer(self) -> ObsNormalizer:
        return self.policy[0]

    @property
    def actor(self) -> ProbabilisticActor:
        return self.policy[1]

    @property
    def policy_net(self) -> PolicyNet:
        """The actor's network (normalized obs -> loc, scale)."""
        return self.actor.module[0].module

    def value(self, td: TensorDictBase) -> TensorDictBase:
        """Normalize ``td``'s observation and write its ``"state_value"`` (no grad)."""
        with torch.no_grad():
            return self.critic(self.normalizer(td))


def make_agent(
    cfg: ModelConfig | None = None, device: torch.device | str | None = None, sizes: dict[str, int] = GROUP_SIZES
) -> ForceGripAgent:
    """Build a :class:`ForceGripAgent` (default sizes when ``cfg`` is None) on ``device``, its inputs
    sized by ``sizes`` (``forcegrip_rl.layout.group_sizes`` of the env's observation spec)."""
    return ForceGripAgent(cfg or ModelConfig(), sizes).to(device or "cpu")


def parameter_counts(agent: ForceGripAgent) -> dict[str, int]:
    """Trainable parameters per component, e.g. ``{"actor/hand": ..., "critic/trunk": ..., "total": ...}``."""
    counts: dict[str, int] = {}
    for role, module in (("actor", agent.policy_net), ("critic", agent.critic.module)):
        parts = {name: getattr(module.encoder, name) for name in ("hand", "object", "gvs", "lvs", "task")}
        parts |= {"trunk": module.trunk, "head": module.head}
        if role == "actor":
            parts["log_std"] = module.scale
        for name, part in parts.items():
            counts[f"{role}/{name}"] = sum(p.numel() for p in part.parameters())
        counts[role] = sum(p.numel() for p in module.parameters())
    counts["total"] = counts["actor"] + counts["critic"]
    return counts


def format_parameter_counts(counts: dict[str, int]) -> str:
    """A two-column text table of :func:`parameter_counts`."""
    width = max(map(len, counts))
    return "\n".join(f"{name:<{width}}  {n:>10,d}" for name, n in counts.items())
