"""Export a trained ForceGrip policy to ONNX: flat observation in, actions out.

    python -m forcegrip_rl.recipes.export --checkpoint runs/c1 --frame unity
    python -m forcegrip_rl.recipes.export --checkpoint runs/c1/checkpoints/epoch_000290.pt --out policy.onnx
    python -m forcegrip_rl.recipes.export --checkpoint runs/c1 --format mlagents

``--format plain`` (default) writes ``<run>/export/policy_epochNNNNNN_<frame>.onnx`` (input
"observation_flat" (batch, 3023) float32, output "action" (batch, 23) in [-1, 1]; normalizer and
deterministic action inside, opset 15 for Unity Sentis). ``--format mlagents`` writes the file the authors' Unity demo loads through ML-Agents
2.3 / Barracuda (input "obs_0", constant outputs, actions in degrees, opset 9) and, next to it,
``<name>_UnityEnvTrainConfig.json`` for the demo's AgentsInferenceManager. Both come with
``<name>.onnx.json`` (observation blocks, frame, action DoFs, contract, checkpoint), and are then
checked against the torch policy with onnxruntime on random observations (skip with ``--no-check``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from forcegrip_rl.deploy import (
    EXPORT_FORMATS,
    FRAMES,
    MLAGENTS_OPSET,
    MLAGENTS_OUTPUTS,
    ONNX_OPSET,
    DemoContract,
    FlatPolicy,
    MLAgentsPolicy,
    export_mlagents,
    export_onnx,
    unity_config_path,
)
from forcegrip_rl.envs import make_sim_config
from forcegrip_rl.layout import FLAT_SIZE
from forcegrip_rl.recipes.cli import int_at_least
from forcegrip_rl.recipes.config import ConfigError, config_to_dict
from forcegrip_rl.recipes.trained import load_agent, paper_label
from forcegrip_rl.runs import RunError, load_checkpoint, run_dir_of

__all__ = ["check_onnx", "export_checkpoint", "main", "reference_outputs"]

CHECK_TOLERANCE = 1e-4
"""Largest |ONNX - torch| output difference ``check_onnx`` accepts (actions in their file's units)."""


def export_checkpoint(
    checkpoint: str | Path,
    out: str | Path | None = None,
    frame: str = "unity",
    opset: int | None = None,
    fmt: str = "plain",
) -> tuple[Path, FlatPolicy | MLAgentsPolicy]:
    """Export the policy of ``checkpoint`` (file or run directory) in ``frame`` and format ``fmt``
    ("plain" at ``opset``, default 15; "mlagents": Unity frame, opset 9); returns the .onnx path
    (default ``<run dir>/export/policy_epochNNNNNN_<frame or mlagents>.onnx``) and the exported policy."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"format must be one of {EXPORT_FORMATS}, got {fmt!r}")
    if fmt == "mlagents" and frame != "unity":
        raise ValueError(
            f"the mlagents format is for the Unity demo, whose observations are in the unity frame, not {frame!r}"
        )
    if fmt == "mlagents" and opset not in (None, MLAGENTS_OPSET):
        raise ValueError(
            f"the mlagents format is written at opset {MLAGENTS_OPSET} (what ML-Agents exports), not {opset}"
        )
    if out is not None and Path(out).suffix != ".onnx":
        raise ValueError(f"--out must name an .onnx file, got {str(out)!r}")
    ckpt = load_checkpoint(checkpoint)
    cfg, agent = load_agent(ckpt, torch.device("cpu"))
    ckpt_path = Path(ckpt["path"])
    if out is None:
        name = "mlagents" if fmt == "mlagents" else frame
        out = run_dir_of(ckpt_path) / "export" / f"policy_epoch{ckpt['epoch']:06d}_{name}.onnx"
    sim = make_sim_config(cfg.env, 1, "cpu", 0)
    meta = {
        "checkpoint": str(ckpt_path),
        "epoch": ckpt["epoch"],
        "label": paper_label(cfg),
        "f_max_kgf": float(cfg.env.f_max),
        "max_delta_deg": float(sim.max_delta_deg),
        "decision_hz": 1.0 / sim.decision_dt,
        "env": config_to_dict(cfg)["env"],  # the run's env and physics, for play to rebuild them
    }
    policy = FlatPolicy(agent, frame)
    if fmt == "mlagents":
        contract = DemoContract.from_configs(cfg.env, sim)
        ml = MLAgentsPolicy(policy, contract)
        return export_mlagents(ml, out, meta), ml
    opset = ONNX_OPSET if opset is None else opset
    return export_onnx(policy, out, {"onnx_opset": opset, **meta}, opset), policy


def reference_outputs(policy: FlatPolicy | MLAgentsPolicy, obs: torch.Tensor) -> dict[str, torch.Tensor]:
    """The torch policy's outputs for ``obs``, by the exported file's output names."""
    with torch.no_grad():
        if isinstance(policy, MLAgentsPolicy):
            return dict(zip(MLAGENTS_OUTPUTS, policy(obs), strict=True))
        return {"action": policy(obs)}


def check_onnx(path: str | Path, policy: FlatPolicy | MLAgentsPolicy, batch: int = 64, seed: int = 0) -> float:
    """Largest |ONNX - torch| difference over every output on ``batch`` random observations
    (onnxruntime, CPU)."""
    try:
        import onnxruntime as ort
    except ImportError as err:
        raise ImportError(f"the check needs onnxruntime: pip install 'forcegrip-rl[export]' ({err})") from err

    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(batch, FLAT_SIZE, generator=g)
    ref = reference_outputs(policy, obs)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(list(ref), {session.get_inputs()[0].name: obs.numpy()})
    return max(float((torch.from_numpy(g) - r).abs().max()) for g, r in zip(got, ref.values(), strict=True))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m forcegrip_rl.recipes.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, help="checkpoint file or run directory (its latest checkpoint)")
    parser.add_argument(
        "--out",
        help="output .onnx path (default: <run dir>/export/policy_epochNNNNNN_<frame>.onnx; _mlagents for --format mlagents)",
    )
    parser.add_argument(
        "--format",
        choices=EXPORT_FORMATS,
        default="plain",
        help="plain (observation_flat -> action, Sentis) or mlagents (the Unity demo's ML-Agents 2.3 / Barracuda)",
    )
    parser.add_argument(
        "--frame", choices=FRAMES, default="unity", help="observation frame: unity (the demo's, default) or ovr (ours)"
    )
    parser.add_argument(
        "--opset",
        type=int_at_least(7),
        help=f"ONNX opset (plain: default {ONNX_OPSET}, Unity Sentis; mlagents: {MLAGENTS_OPSET} only)",
    )
    parser.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison with the torch policy")
    args = parser.parse_args(argv)
    try:
        path, policy = export_checkpoint(args.checkpoint, args.out, args.frame, args.opset, args.format)
        written = [path, path.with_suffix(path.suffix + ".json")]
        if args.format == "mlagents":
            written.append(unity_config_path(path))
        print("wrote " + ", ".join(map(str, written)))
        if args.format == "mlagents":
            for step in policy.contract.unity_setup():
                print(f"note: in the Unity project, {step}")
        if args.no_check:
            return 0
        diff = check_onnx(path, policy)
    except (RunError, ConfigError, ImportError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"onnxruntime vs torch: max |output difference| = {diff:.2e} (tolerance {CHECK_TOLERANCE:g})")
    if not diff <= CHECK_TOLERANCE:
        print("error: the ONNX model does not reproduce the torch policy", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
