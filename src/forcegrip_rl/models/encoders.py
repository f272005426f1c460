"""Per-feature-subset encoders of the ForceGrip observation (paper, "Networks").

The observation arrives as five tensors (see ``forcegrip_rl.models.OBS_KEYS``): hand state H (186),
object low-dim part of O (gravity, closest-point vectors, normals: 141), the global voxel grid GVS
(9x5x10 cells), the 17 local voxel grids LVS (2160 cells) and task T (contact forces, trigger
history, previous action: 86). Each subset gets its own encoder; :class:`ObservationEncoder`
runs them and concatenates their features. With ``el_off=True`` (the paper's EL-off ablation) the
hand, object and task vectors skip their encoders and enter the concatenation raw; the voxel
encoders stay.

Every module here takes plain tensors with any number of leading batch dimensions and knows
nothing about TensorDicts or RL; ``forcegrip_rl.models.policy`` wraps them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F
from torchrl.modules import MLP

from forcegrip_rl.assets import load_hand_spec

__all__ = [
    "ACTIVATIONS",
    "GlobalVoxelEncoder",
    "GlobalVoxelMLPEncoder",
    "LocalVoxelEncoder",
    "ObservationEncoder",
    "VectorEncoder",
]

ACTIVATIONS: dict[str, type[nn.Module]] = {"elu": nn.ELU, "relu": nn.ReLU, "silu": nn.SiLU, "tanh": nn.Tanh}


class VectorEncoder(nn.Module):
    """MLP over one flat feature vector, activation after every layer: (..., in) -> (..., widths[-1])."""

    def __init__(self, in_features: int, widths: Sequence[int], activation: type[nn.Module]):
        super().__init__()
        self.out_features = widths[-1]
        self.net = MLP(
            in_features=in_features,
            out_features=widths[-1],
            num_cells=list(widths[:-1]),
            activation_class=activation,
            activate_last_layer=True,
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _Patches3d(torch.autograd.Function):
    """3x3x3 patches of a channels-last grid, zero-padded by 1: (B, D, H, W, C) -> (B, Do, Ho, Wo, 27, C)
    at ``stride``, offsets in (depth, height, width) row-major order. The backward adds each offset's
    gradient into one padded buffer in place (autograd's own backward of 27 slices would build 27
    full-size zero tensors and sum them)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, stride: int) -> torch.Tensor:
        d, h, w = x.shape[1:4]
        out = [(n - 1) // stride + 1 for n in (d, h, w)]
        ctx.stride, ctx.shape = stride, x.shape
        xp = F.pad(x, (0, 0, 1, 1, 1, 1, 1, 1))
        return torch.stack([xp[:, i:, j:, k:][:, : stride * out[0] : stride, : stride * out[1] : stride, : stride * out[2] : stride]
                            for i in range(3) for j in range(3) for k in range(3)], dim=-2)  # fmt: skip

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        s = ctx.stride
        b, d, h, w, c = ctx.shape
        out = grad.shape[1:4]
        gp = grad.new_zeros(b, d + 2, h + 2, w + 2, c)
        for n, (i, j, k) in enumerate((i, j, k) for i in range(3) for j in range(3) for k in range(3)):
            gp[:, i : i + s * out[0] : s, j : j + s * out[1] : s, k : k + s * out[2] : s] += grad[..., n, :]
        return gp[:, 1:-1, 1:-1, 1:-1], None


def _conv3d_im2col(x: torch.Tensor, conv: nn.Conv3d) -> torch.Tensor:
    """``conv`` (3x3x3, padding 1) on a channels-last grid (B, D, H, W, C) -> (B, Do, Ho, Wo, C_out) as one
    matrix product of its patches with the weight (im2col)."""
    patches = _Patches3d.apply(x, conv.stride[0])
    weight = conv.weight.permute(0, 2, 3, 4, 1).flatten(1)  # (C_out, 27 C): offset-major, as the patches
    return F.linear(patches.flatten(-2), weight, conv.bias)


class GlobalVoxelEncoder(nn.Module):
    """Small 3D CNN over the wrist-mounted global voxel grid.

    Input (..., 9, 5, 10) occupancies in [0, 1] (2 cm cells, grid axes as in ``meta_hand.json``).
    Layers: one stride-1 3x3x3 conv per entry of ``channels`` but the last, then a stride-2 3x3x3
    conv with ``channels[-1]`` filters (9x5x10 -> 5x3x5), flatten, linear to ``out_features``.
    ``bf16``: the convolutions run under bfloat16 autocast (their output is cast back to float32
    before the linear layer; parameters and gradients stay float32).
    ``channels_last``: the convolutions' weights and activations are kept channels-last
    (``torch.channels_last_3d``, the layout cuDNN's 3D kernels compute in, so it need not transpose
    around every convolution and its gradient); the same function and state dict as the default
    layout (the flatten before the linear layer reads channels first either way).
    ``im2col``: each convolution is computed as one matrix product of its 3x3x3 patches with its weight
    (channels-last throughout, no cuDNN convolution), the same function and state dict: on a GPU the
    grids are too small for cuDNN's 3D kernels to run near the hardware's rate.
    """

    def __init__(
        self,
        grid_shape: Sequence[int],
        channels: Sequence[int],
        out_features: int,
        activation: type[nn.Module],
        bf16: bool = False,
        channels_last: bool = False,
        im2col: bool = False,
    ):
        super().__init__()
        if channels_last and im2col:
            raise ValueError(
                "GlobalVoxelEncoder: channels_last and im2col exclude each other (im2col is channels-last)"
            )
        self.grid_shape = tuple(grid_shape)
        self.out_features = out_features
        self.bf16 = bf16
        self.im2col = im2col
        self.memory_format = torch.channels_last_3d if channels_last else torch.contiguous_format
        layers: list[nn.Module] = []
        in_ch = 1
        for i, ch in enumerate(channels):
            stride = 2 if i == len(channels) - 1 else 1
            layers += [nn.Conv3d(in_ch, ch, kernel_size=3, stride=stride, padding=1), activation()]
            in_ch = ch
        self.conv = nn.Sequential(*layers).to(memory_format=self.memory_format)
        reduced = [(n - 1) // 2 + 1 for n in self.grid_shape]
        self.proj = nn.Sequential(nn.Linear(in_ch * reduced[0] * reduced[1] * reduced[2], out_features), activation())

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        batch = grid.shape[:-3]
        if self.im2col:
            return self._forward_im2col(grid).reshape(*batch, self.out_features)
        with torch.autocast(grid.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            x = grid.reshape(-1, 1, *self.grid_shape)
            if self.memory_format is not torch.contiguous_format:  # (a traced no-op copy would reach ONNX)
                x = x.contiguous(memory_format=self.memory_format)
            x = self.conv(x)
        return self.proj(x.float().flatten(1)).reshape(*batch, self.out_features)

    def _forward_im2col(self, grid: torch.Tensor) -> torch.Tensor:
        with torch.autocast(grid.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            x = grid.reshape(-1, *self.grid_shape, 1)
            for layer in self.conv:
                x = _conv3d_im2col(x, layer) if isinstance(layer, nn.Conv3d) else layer(x)
        linear = self.proj[0]  # its input columns are channels-first: read them in the patches' order
        c = x.shape[-1]
        weight = linear.weight.unflatten(1, (c, -1)).transpose(1, 2).flatten(1)
        return self.proj[1](F.linear(x.float().flatten(1), weight, linear.bias))


class GlobalVoxelMLPEncoder(nn.Module):
    """MLP over the flattened global voxel grid: (..., 9, 5, 10) -> (..., out_features), a cheaper
    alternative to :class:`GlobalVoxelEncoder`'s 3D CNN for the same input (matrix products only: on
    a GPU the CNN's small 3D convolutions were most of an update's time). Layers: ``hidden`` widths,
    then ``out_features``, an activation after every layer."""

    def __init__(
        self, grid_shape: Sequence[int], hidden: Sequence[int], out_features: int, activation: type[nn.Module]
    ):
        super().__init__()
        self.out_features = out_features
        self.net = VectorEncoder(math.prod(grid_shape), [*hidden, out_features], activation)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return self.net(grid.flatten(-3))


class LocalVoxelEncoder(nn.Module):
    """Per-grid encoder of the 17 local voxel sensors (palm and phalanges).

    The flat (..., 2160) LVS vector is split into the 17 grids in observation order (shapes from
    ``meta_hand.json``: 8x4x14, 6x4x14, 10x4x6, 4x4x4, ...). Each grid has its own linear layer to
    ``grid_features`` values (a grid is one body part, so weights are not shared), then the 17
    embeddings are concatenated and projected to ``out_features``. Per-grid rather than one MLP over
    the flat vector, so that a phalanx's contact pattern is summarized before it is mixed with the
    others.
    """

    def __init__(
        self,
        grid_shapes: Sequence[Sequence[int]],
        grid_features: int,
        out_features: int,
        activation: type[nn.Module],
    ):
        super().__init__()
        self.grid_sizes = [int(torch.tensor(s).prod()) for s in grid_shapes]
        self.in_features = sum(self.grid_sizes)
        self.out_features = out_features
        self.grids = nn.ModuleList(nn.Sequential(nn.Linear(n, grid_features), activation()) for n in self.grid_sizes)
        self.proj = nn.Sequential(nn.Linear(grid_features * len(self.grid_sizes), out_features), activation())

    def forward(self, lvs: torch.Tensor) -> torch.Tensor:
        parts = lvs.split(self.grid_sizes, dim=-1)
        return self.proj(torch.cat([enc(p) for enc, p in zip(self.grids, parts, strict=True)], dim=-1))


class ObservationEncoder(nn.Module):
    """All subset encoders side by side: (hand, object, gvs, lvs, task) -> (..., out_features).

    Args:
        sizes: input sizes of the hand, object and task vectors (``forcegrip_rl.layout.group_sizes``
            of the env's observation spec: 186, 141, 86).
        hand_widths, object_widths, task_widths: MLP layer widths of the hand, object and task encoders.
        gvs_channels, gvs_features: conv channels and output width of :class:`GlobalVoxelEncoder`.
        gvs_bf16: its convolutions under bfloat16 autocast.
        gvs_channels_last: its convolutions in the channels-last layout.
        gvs_im2col: its convolutions as matrix products of their patches.
        gvs_mlp_hidden: not None: the global voxel grid goes through :class:`GlobalVoxelMLPEncoder`
            with these hidden widths instead of the CNN (``gvs_channels`` and the CNN's levers unused).
        lvs_grid_features, lvs_features: per-grid and output widths of :class:`LocalVoxelEncoder`.
        activation: key of :data:`ACTIVATIONS`.
        el_off: EL-off ablation: no hand/object/task encoders, their raw vectors are concatenated.
    """

    def __init__(
        self,
        *,
        sizes: dict[str, int],
        hand_widths: Sequence[int],
        object_widths: Sequence[int],
        task_widths: Sequence[int],
        gvs_channels: Sequence[int],
        gvs_features: int,
        gvs_bf16: bool = False,
        gvs_channels_last: bool = False,
        gvs_im2col: bool = False,
        gvs_mlp_hidden: Sequence[int] | None = None,
        lvs_grid_features: int,
        lvs_features: int,
        activation: str,
        el_off: bool,
    ):
        super().__init__()
        act = ACTIVATIONS[activation]
        spec = load_hand_spec()
        self.el_off = el_off
        if el_off:
            self.hand, self.object, self.task = nn.Identity(), nn.Identity(), nn.Identity()
            low_dim = sizes["hand"] + sizes["object"] + sizes["task"]
        else:
            self.hand = VectorEncoder(sizes["hand"], hand_widths, act)
            self.object = VectorEncoder(sizes["object"], object_widths, act)
            self.task = VectorEncoder(sizes["task"], task_widths, act)
            low_dim = hand_widths[-1] + object_widths[-1] + task_widths[-1]
        if gvs_mlp_hidden is not None:
            self.gvs = GlobalVoxelMLPEncoder(spec.gvs_shape, gvs_mlp_hidden, gvs_features, act)
        else:
            self.gvs = GlobalVoxelEncoder(
                spec.gvs_shape,
                gvs_channels,
                gvs_features,
                act,
                bf16=gvs_bf16,
                channels_last=gvs_channels_last,
                im2col=gvs_im2col,
            )
        self.lvs = LocalVoxelEncoder(spec.lvs_shapes, lvs_grid_features, lvs_features, act)
        self.out_features = low_dim + gvs_features + lvs_features

    def forward(
        self,
        hand: torch.Tensor,
        obj: torch.Tensor,
        gvs: torch.Tensor,
        lvs: torch.Tensor,
        task: torch.Tensor,
    ) -> torch.Tensor:
        return torch.cat([self.hand(hand), self.object(obj), self.gvs(gvs), self.lvs(lvs), self.task(task)], dim=-1)
