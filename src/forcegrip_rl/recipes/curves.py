"""Training curves of one or more runs as a PNG (the paper's reward-curve figure).

    python -m forcegrip_rl.recipes.curves runs/c1 runs/c4 runs/pr_off --out curves.png
    python -m forcegrip_rl.recipes.curves runs/c1 --column force_reward --smooth 20

Each run is labelled by its name. The ``reward`` of a run trained without the proximity term (its
``config.toml`` says ``env.proximity_reward = false``, as ``recipes/pr_off.toml``) is doubled, as in the
paper's figure; other columns are plotted as logged.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from forcegrip_rl.eval.plots import training_curves
from forcegrip_rl.recipes.cli import int_at_least
from forcegrip_rl.recipes.config import load_config
from forcegrip_rl.runs import CSVLog, RunError

__all__ = ["main"]


def _label(run_dir: Path) -> str:
    name = run_dir.resolve().name  # "." names the folder it is
    return {"pr_off": "PR-off", "el_off": "EL-off"}.get(name, name.upper() if len(name) <= 3 else name)


def _without_proximity_reward(run_dir: Path) -> bool:
    """Whether the run in ``run_dir`` trained without the proximity reward (its ``config.toml``; a
    bare log without one counts as trained with it)."""
    config = run_dir / "config.toml"
    return config.is_file() and not load_config(config).env.proximity_reward


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m forcegrip_rl.recipes.curves", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run directories (each holds log.csv)")
    p.add_argument("--out", default="training_curves.png", help="output PNG (default: %(default)s)")
    p.add_argument("--column", default="reward", help="log.csv column to plot (default: reward)")
    p.add_argument(
        "--smooth", type=int_at_least(1), default=10, help="moving-average window [epochs] (default: %(default)s)"
    )
    args = p.parse_args(argv)
    logs, scale = {}, {}
    try:
        for run in map(Path, args.runs):
            log = run / "log.csv" if run.is_dir() else run
            if not log.is_file():
                raise ValueError(f"{log} does not exist")
            fields = CSVLog(log).fields
            if fields is None:
                raise ValueError(f"{log} is not a training log (no header with an epoch column)")
            if args.column not in fields:
                raise ValueError(f"{log} has no column {args.column!r}; its columns: {', '.join(fields)}")
            run_dir = run if run.is_dir() else run.parent
            label = _label(run_dir)
            if label in logs:
                raise ValueError(f"two runs would share the label {label!r} ({logs[label].parent}, {run_dir})")
            logs[label] = log
            if args.column == "reward" and _without_proximity_reward(run_dir):
                scale[label] = 2.0
        path = training_curves(logs, args.out, column=args.column, scale=scale, smooth=args.smooth)
    except (OSError, ValueError, RunError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
