"""Deployment: a trained policy as one module from the flat 3023-value observation to the 23
actions, its ONNX export, and the layout file that tells an app what goes in and comes out.

``FlatPolicy`` is what a VR app runs every decision (30 Hz): the observation in the spec's order
(meta_hand.json ``observation_layout``) and frame (``"ovr"`` ours, ``"unity"`` the released Unity
policy's: x of every 3-vector negated), the observation normalizer's statistics frozen in, and the
deterministic action (tanh of the Gaussian mean, what evaluation runs). Its output for a batch equals
``agent.policy`` under ``ExplorationType.DETERMINISTIC`` on the env's nested observation (tested).
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from forcegrip_rl.assets import load_hand_json, load_hand_spec
from forcegrip_rl.models import ForceGripAgent
from forcegrip_rl.transforms.observations import FLAT_SIZE, FLAT_SLICES, OBJECT_PARTS, TASK_PARTS, unity_x_mask

__all__ = ["FRAMES", "ONNX_OPSET", "FlatPolicy", "export_onnx", "policy_layout"]

FRAMES = ("ovr", "unity")
INPUT_NAME, OUTPUT_NAME = "observation_flat", "action"


class FlatPolicy(nn.Module):
    """Deterministic ForceGrip policy on the flat observation: ``forward(obs)`` with ``obs`` (B, 3023)
    float32 in ``frame`` returns (B, 23) actions in [-1, 1], the change of each DoF's PD target as a
    fraction of 5 deg, in the spec's action order. A frozen copy of ``agent`` (later training does
    not change it)."""

    def __init__(self, agent: ForceGripAgent, frame: str = "ovr"):
        super().__init__()
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        self.frame = frame
        normalizer = agent.normalizer
        self.clip = float(normalizer.clip)
        self.stats = copy.deepcopy(normalizer.stats).cpu()
        self.net = copy.deepcopy(agent.policy_net).cpu()
        self.gvs_shape = tuple(load_hand_spec().gvs_shape)
        self.register_buffer(
            "sign", torch.where(unity_x_mask(), -1.0, 1.0) if frame == "unity" else torch.ones(FLAT_SIZE)
        )
        self.eval().requires_grad_(False)

    @staticmethod
    def _part(x: torch.Tensor, key) -> torch.Tensor:
        return x[:, FLAT_SLICES[key]]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.ndim != 2 or obs.shape[1] != FLAT_SIZE:
            raise ValueError(f"FlatPolicy expects (batch, {FLAT_SIZE}) observations, got {tuple(obs.shape)}")
        x = obs * self.sign  # to our OVR frame (negation is its own inverse)
        hand = self._part(x, ("obs", "hand"))
        obj = torch.cat([self._part(x, k) for k in OBJECT_PARTS], dim=1)
        task = torch.cat([self._part(x, k) for k in TASK_PARTS], dim=1)
        gvs = self._part(x, ("obs", "gvs")).reshape(-1, *self.gvs_shape)
        lvs = self._part(x, ("obs", "lvs"))
        hand, obj, task = (
            self.stats[name].normalize(v, self.clip) for name, v in zip(("hand", "object", "task"), (hand, obj, task))
        )
        loc, _ = self.net(hand, obj, gvs, lvs, task)
        return torch.tanh(loc)


def policy_layout(policy: FlatPolicy, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """What an app needs to drive the exported policy: input/output names and shapes, the frame,
    the observation blocks (offset, size, units, content, from meta_hand.json) and the action DoFs."""
    hand = load_hand_json()
    dofs = [d["label"] for d in sorted((d for j in hand["joints"] for d in j["dofs"]), key=lambda d: d["action_index"])]
    return {
        "input": {"name": INPUT_NAME, "shape": ["batch", FLAT_SIZE], "dtype": "float32", "frame": policy.frame},
        "output": {
            "name": OUTPUT_NAME,
            "shape": ["batch", len(dofs)],
            "range": [-1.0, 1.0],
            "meaning": "change of each DoF's PD target per decision, as a fraction of 5 deg (negative = flexion)",
            "dofs": dofs,
        },
        "decision_hz": 30,
        "frame_note": "ovr: right-handed OVR wrist frame of meta_hand.json; unity: x of every 3-vector negated",
        "observation_blocks": hand["observation_layout"]["blocks"],
        **(meta or {}),
    }


ONNX_OPSET = 15
"""Default ONNX opset: the newest one every Unity Sentis release imports (7-15; 2.6+ up to 25)."""


@contextlib.contextmanager
def _quiet_exporter():
    """Silence the exporter's progress notes and warnings (opset down-conversion, torchvision ops,
    deprecations); the written opset is checked afterwards instead."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "onnxscript", "onnx_ir")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_onnx(
    policy: FlatPolicy, path: str | Path, meta: dict[str, Any] | None = None, opset: int = ONNX_OPSET
) -> Path:
    """Write ``policy`` as ONNX (dynamic batch, ``opset``) to ``path`` and its :func:`policy_layout`
    next to it (``<path>.json``). Needs the ``onnx`` and ``onnxscript`` packages
    (``pip install 'forcegrip-rl[export]'``)."""
    try:
        import onnx
        import onnxscript  # noqa: F401
    except ImportError as err:
        raise ImportError(f"ONNX export needs onnx and onnxscript: pip install 'forcegrip-rl[export]' ({err})") from err
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(2, FLAT_SIZE)
    with _quiet_exporter():
        program = torch.onnx.export(
            policy,
            (example,),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_shapes=({0: torch.export.Dim("batch")},),
            opset_version=opset,
            dynamo=True,
            external_data=False,
            verbose=False,
        )
    program.save(str(path), external_data=False)
    written = next(o.version for o in onnx.load(str(path)).opset_import if o.domain in ("", "ai.onnx"))
    if written != opset:  # torch writes 18 and converts down; a failed conversion keeps 18
        path.unlink()
        raise ValueError(f"the policy could not be converted to ONNX opset {opset} (the exporter wrote {written})")
    layout = policy_layout(policy, {"onnx_opset": opset, **(meta or {})})
    path.with_suffix(path.suffix + ".json").write_text(json.dumps(layout, indent=1))
    return path
