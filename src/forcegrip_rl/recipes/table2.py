"""Table 2 of several runs beside the paper's, from their evaluations (one markdown table).

    python -m forcegrip_rl.recipes.table2 runs/c1 runs/c4 runs/pr_off --out table2.md
    python -m forcegrip_rl.recipes.table2 benchmarks/chains/*/ --epoch 236 --png table2.png

Each argument is a run directory (its evaluations are in ``<run>/eval``) or a folder of evaluations
(``evaluate --out``): the ``table2_epochNNNNNN.json`` files ``recipes.evaluate`` writes and, beside them,
``can_squeeze_epochNNNNNN.json``. Of each folder the table takes the latest Table 2 evaluation at or
before ``--epoch`` (default: the latest), so runs compare at the same training budget, and the can
squeeze of that same epoch where there is one. A row names its folder and the column of the paper's
Table 2 its run reproduces (C1..C6, PR-off, EL-off: the evaluation's ``label``, from the run's config);
two runs of one column (e.g. ``c1`` and its ``c1_gvsmlp`` twin) are two rows, in the paper's order.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from forcegrip_rl.eval.metrics import PAPER_CAN_SQUEEZE_R, PAPER_TABLE2
from forcegrip_rl.eval.plots import table2_figure
from forcegrip_rl.recipes.cli import int_at_least
from forcegrip_rl.runs import atomic_write

__all__ = ["in_paper_order", "main", "markdown", "row_of"]

_EVAL = re.compile(r"^table2_epoch(\d{6})\.json$")


def _eval_dir(path: Path) -> Path:
    if not path.is_dir():
        raise ValueError(f"{path} is not a directory")
    return path / "eval" if (path / "eval").is_dir() else path


def row_of(folder: Path, epoch: int | None = None) -> dict[str, Any]:
    """The Table 2 row of one run: its latest evaluation at or before ``epoch`` (None: the latest)
    and the can squeeze of that epoch (``r`` is None without one). A ValueError names a folder
    without a usable evaluation."""
    evals = _eval_dir(folder)
    found = sorted((int(m[1]), p) for p in evals.iterdir() if (m := _EVAL.match(p.name)))
    usable = [(e, p) for e, p in found if epoch is None or e <= epoch]
    if not usable:
        at = "" if epoch is None else f" at or before epoch {epoch}"
        raise ValueError(f"{evals} has no table2_epochNNNNNN.json{at} (recipes.evaluate writes them)")
    at_epoch, path = usable[-1]
    squeeze = path.with_name(f"can_squeeze_epoch{at_epoch:06d}.json")
    try:
        result = json.loads(path.read_text())
        row = {key: result[key] for key in ("label", "epoch", "episodes", "esr", "pr", "fr")}
        row["r"] = json.loads(squeeze.read_text())["pearson_r"] if squeeze.is_file() else None
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{path} or its can squeeze is not an evaluation ({err})") from None
    row["run"] = (evals.parent if evals.name == "eval" else evals).resolve().name
    return row


def _cell(ours: float | None, paper: float | None, fmt: str, factor: float = 1.0) -> str:
    mine = "-" if ours is None else format(ours * factor, fmt)
    return mine if paper is None else f"{mine} ({format(paper * factor, fmt)})"


def in_paper_order(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The rows in the order of the paper's Table 2 (C1..C6, PR-off, EL-off), then by run name."""
    order = {label: i for i, label in enumerate(PAPER_TABLE2)}
    return sorted(rows, key=lambda r: (order.get(r["label"], len(order)), r["label"], r["run"]))


def markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as one table, the paper's numbers in parentheses, in the paper's order."""
    lines = [
        "| run | column | epoch | episodes | ESR % (paper) | PR (paper) | FR (paper) | can-squeeze r (paper) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in in_paper_order(rows):
        paper = PAPER_TABLE2.get(row["label"], {})
        lines.append(
            f"| {row['run']} | {row['label']} | {row['epoch']} | {row['episodes']} "
            f"| {_cell(row['esr'], paper.get('esr'), '.2f', 100.0)} | {_cell(row['pr'], paper.get('pr'), '.3f')} "
            f"| {_cell(row['fr'], paper.get('fr'), '.3f')} "
            f"| {_cell(row['r'], PAPER_CAN_SQUEEZE_R['ForceGrip'] if row['label'] == 'C1' else None, '.3f')} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m forcegrip_rl.recipes.table2", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run directories or folders of evaluations")
    p.add_argument(
        "--epoch", type=int_at_least(0), help="each run's latest evaluation at or before this epoch (default: latest)"
    )
    p.add_argument("--out", help="also write the table to this markdown file")
    p.add_argument("--png", help="also draw the table as bars beside the paper's (PNG)")
    args = p.parse_args(argv)
    try:
        rows = [row_of(Path(run), args.epoch) for run in args.runs]
        names = [row["run"] for row in rows]
        if len(set(names)) < len(names):
            raise ValueError(
                f"two folders share a run name: {', '.join(sorted({n for n in names if names.count(n) > 1}))}"
            )
        table = markdown(rows)
        if args.out:
            atomic_write(args.out, table)
        print(table, end="")
        if args.png:
            print(f"figure: {table2_figure(in_paper_order(rows), PAPER_TABLE2, args.png)}", file=sys.stderr)
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
