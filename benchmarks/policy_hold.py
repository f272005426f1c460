"""Can a policy hold a released object and regulate its grip? The grip-physics protocols, run in the
full env with any policy source (a checkpoint, an ``.onnx`` or ``scripted``) instead of only the
scripted controller (issue: grip physics; ``grip_range.py`` runs the simulator alone).

Protocols, wrist still unless ``--wrist-motion``, every world starting a new episode at decision 0:
- ``levels``: the trigger held at each of ``--levels`` for ``--seconds``: the fraction of worlds that
  never restart (object kept: no termination, which the env declares when the object leaves the hand),
  and the median grip and median |grip - 10 u| [kgf] over the last second of those worlds;
- ``staircase``: 1 s at u = 0, then u = 0, 0.1, .., 1 for 1 s each (the grip-physics issue's
  staircase): median |grip - 10 u| per level after 0.3 s of settling, Pearson r, fraction holding.

    python benchmarks/policy_hold.py --policy policies/c1.pt --objects random can --worlds 16
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch
from benchmarks_common import emit

from forcegrip_rl.eval.metrics import pearson_r
from forcegrip_rl.recipes.config import resolve_device
from forcegrip_rl.recipes.play import play
from forcegrip_rl.recipes.sources import PolicySource, load_source

F_MAX = 10.0  # [kgf] at u = 1


def _run(policy: PolicySource, u: torch.Tensor, args, obj: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Play the trigger values ``u`` (T, one per decision of ``policy``); returns (trigger, grip, holding) of shapes (T, W), (T, W), (W,)."""
    with tempfile.TemporaryDirectory() as tmp:
        profile = Path(tmp) / "u.csv"
        profile.write_text("\n".join(f"{x:.4f}" for x in u.tolist()) + "\n")
        res = play(
            policy,
            str(profile),
            worlds=args.worlds,
            obj=obj,
            wrist_motion=args.wrist_motion,
            device=args.device,
            seed=args.seed,
        )
    starts = torch.tensor(res["episode_start"])  # (T, W)
    holding = ~starts[1:].any(0)
    return torch.tensor(res["trigger"]), torch.tensor(res["grip_kgf"]), holding


def levels(policy: PolicySource, args, obj: str) -> list[dict]:
    hz = policy.decision_hz
    rows, steps, last = [], round(args.seconds * hz), round(hz)
    for level in args.levels:
        _, grip, holding = _run(policy, torch.full((steps,), level), args, obj)
        g = grip[-last:, holding]
        rows.append(
            {
                "trigger": level,
                "target_kgf": F_MAX * level,
                "holding": float(holding.float().mean()),
                "median_grip_kgf": float(g.median()) if g.numel() else None,
                "median_abs_error_kgf": float((g - F_MAX * level).abs().median()) if g.numel() else None,
            }
        )
    return rows


def staircase(policy: PolicySource, args, obj: str, steps_per_level: int = 11) -> dict:
    hz = policy.decision_hz
    per, settle = round(hz), round(0.3 * hz)
    u_levels = torch.linspace(0.0, 1.0, steps_per_level)
    u = torch.cat([torch.zeros(per), u_levels.repeat_interleave(per)])
    trig, grip, holding = _run(policy, u, args, obj)
    errors, t_all, g_all = [], [], []
    for k in range(steps_per_level):
        window = slice(per + k * per + settle, per + (k + 1) * per)
        t, g = F_MAX * trig[window, holding], grip[window, holding]
        errors.append(float((g - t).abs().median()) if g.numel() else None)
        t_all.append(t.flatten())
        g_all.append(g.flatten())
    t, g = torch.cat(t_all), torch.cat(g_all)
    return {
        "median_abs_error_per_level": errors,
        "pearson_r": pearson_r(t, g) if t.numel() > 2 else None,
        "holding": float(holding.float().mean()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", default="scripted", help="checkpoint, run directory, .onnx or 'scripted'")
    p.add_argument("--objects", nargs="+", default=["random", "can"], help="play's --object values")
    p.add_argument("--protocols", nargs="+", default=["levels", "staircase"], choices=["levels", "staircase"])
    p.add_argument("--levels", nargs="+", type=float, default=[0.2, 0.5, 1.0], help="trigger levels of 'levels'")
    p.add_argument("--seconds", type=float, default=2.5, help="length of each 'levels' run [s]")
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--wrist-motion", action="store_true")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--out", default=None, help="append one JSON line per object and protocol to this file")
    args = p.parse_args(argv)
    # one source for every run; times in its own decisions (its physics may not be the default 30 Hz)
    policy = load_source(args.policy, resolve_device(args.device))
    for obj in args.objects:
        common = {"policy": str(args.policy), "object": obj, "worlds": args.worlds, "wrist_motion": args.wrist_motion}
        if "levels" in args.protocols:
            emit(
                {**common, "protocol": "levels", "seconds": args.seconds, "levels": levels(policy, args, obj)},
                args.out,
            )
        if "staircase" in args.protocols:
            emit({**common, "protocol": "staircase", **staircase(policy, args, obj)}, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
