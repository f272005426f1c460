"""Figures: the can-squeeze scatter, training curves and Table 2 beside the paper's (matplotlib, Agg canvas, PNG files).

Uses ``matplotlib.figure.Figure`` with the Agg canvas directly, so no pyplot state or display is
involved.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from forcegrip_rl.runs import CSVLog

__all__ = ["can_squeeze_figure", "read_log", "table2_figure", "tracking_figure", "training_curves"]


def _save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (``.png`` added to a name without a suffix, as matplotlib does);
    returns the path written."""
    path = Path(path)
    path = path if path.suffix else path.with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    return path


def can_squeeze_figure(
    trigger: torch.Tensor,
    grip_kgf: torch.Tensor,
    path: str | Path,
    *,
    r: float | None = None,
    f_max: float = 10.0,
    title: str = "Can squeeze",
) -> Path:
    """Scatter of trigger u in [0, 1] against measured total grip force [kgf], with the ideal
    line ``grip = f_max * u`` (y = 10x) and Pearson r in the title. Returns the PNG path."""
    fig = Figure(figsize=(4.5, 4.0))
    ax = fig.add_subplot()
    ax.scatter(trigger.cpu().numpy(), grip_kgf.cpu().numpy(), s=12, alpha=0.6, label="measured")
    ax.plot([0.0, 1.0], [0.0, f_max], "k--", lw=1, label=f"y = {f_max:g}x")
    ax.set_xlabel("trigger u")
    ax.set_ylabel("total grip force [kgf]")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(bottom=0.0)
    ax.set_title(title if r is None else f"{title} (r = {r:.3f})")
    ax.legend(loc="upper left")
    return _save(fig, path)


def tracking_figure(
    trigger: torch.Tensor,
    grip_kgf: torch.Tensor,
    episode_start: torch.Tensor,
    path: str | Path,
    *,
    dt: float,
    f_max: float = 10.0,
    title: str = "Grip force tracking",
    max_panels: int = 4,
) -> Path:
    """Target ``f_max * u(t)`` and measured total grip [kgf] against time [s], one panel per world
    (first ``max_panels``), with the decisions where a new episode started marked. Inputs (T, W)."""
    worlds = min(trigger.shape[1], max_panels)
    t = torch.arange(trigger.shape[0]) * dt
    fig = Figure(figsize=(7.0, 1.9 * worlds + 0.6))
    axes = [fig.add_subplot(worlds, 1, k + 1) for k in range(worlds)]
    for k, ax in enumerate(axes):
        ax.plot(t.numpy(), (f_max * trigger[:, k]).numpy(), "k--", lw=1.0, label=f"target {f_max:g} kgf x u")
        ax.plot(t.numpy(), grip_kgf[:, k].numpy(), lw=1.2, label="measured grip")
        for start in t[1:][episode_start[1:, k].bool()]:  # the first decision always starts one
            ax.axvline(float(start), color="r", lw=0.8, alpha=0.6)
        ax.set_ylabel(f"world {k}\n[kgf]")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s] (red: object lost, new episode)")
    return _save(fig, path)


def read_log(path: str | Path, column: str) -> tuple[list[float], list[float]]:
    """(epochs, values) of one numeric column of a training ``log.csv``, in epoch order, NaN for
    empty cells; the rows are the ones training resumes from (:class:`~forcegrip_rl.runs.CSVLog`: a
    row cut short by a kill is left out, a repeated epoch keeps its last row)."""
    log = CSVLog(path)
    if log.fields is None or column not in log.fields:
        raise ValueError(f"{path} has no 'epoch' and {column!r} columns (columns: {log.fields})")
    if not log.rows:
        raise ValueError(f"{path} has no complete row to plot")
    by_epoch = {int(r["epoch"]): r[column] for r in log.rows}
    values = []
    for epoch, cell in sorted(by_epoch.items()):
        try:
            values.append(float(cell) if cell else math.nan)
        except ValueError:
            raise ValueError(f"{path}: column {column!r} is not a number at epoch {epoch} ({cell!r})") from None
    return [float(e) for e in sorted(by_epoch)], values


def _moving_average(y: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over each ``window`` consecutive values of the finite ones (NaN: an epoch in which no
    episode ended, say); NaN only where the whole window is NaN."""
    windows = y.unfold(0, window, 1)
    finite = windows.isfinite()
    return windows.where(finite, 0.0).sum(-1) / finite.sum(-1)


def training_curves(
    logs: Mapping[str, str | Path],
    path: str | Path,
    *,
    column: str = "reward",
    scale: Mapping[str, float] | None = None,
    smooth: int = 1,
) -> Path:
    """One line per run (label -> ``log.csv``) of ``column`` against epoch. Returns the PNG path.

    Args:
        logs: curve label (e.g. "C1", "PR-off") -> CSV log written by the PPO recipe.
        path: output PNG.
        column: log column to plot (default: mean reward per decision).
        scale: per-label factor, e.g. ``{"PR-off": 2.0}`` as in the paper (its reward lacks r_p).
        smooth: moving-average window [epochs]; 1 = raw.
    """
    scale = scale or {}
    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.add_subplot()
    for label, log in logs.items():
        x, y = read_log(log, column)
        y = torch.tensor(y, dtype=torch.float64) * scale.get(label, 1.0)
        if smooth > 1 and len(y) >= smooth:
            y = _moving_average(y, smooth)
            x = x[smooth - 1 :]
        suffix = f" (x{scale[label]:g})" if label in scale else ""
        ax.plot(x, y.numpy(), lw=1.2, marker="o" if len(x) <= 2 else None, ms=4, label=label + suffix)
    ax.set_xlabel("epoch")
    ax.set_ylabel(column)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def table2_figure(
    rows: Sequence[Mapping[str, float | str]],
    paper: Mapping[str, Mapping[str, float]],
    path: str | Path,
) -> Path:
    """Table 2 as bars: one panel each for ESR [%], PR and FR, a bar per row (``run``, ``label``,
    ``esr`` in [0, 1], ``pr``, ``fr``) and beside it, hatched, the paper's number of the column the row
    reproduces (``paper[label]``; none for a label the paper lacks). Returns the PNG path."""
    fig = Figure(figsize=(3.2 * 3, 3.6))
    x = torch.arange(len(rows)).numpy()
    for i, (key, name, factor) in enumerate((("esr", "ESR [%]", 100.0), ("pr", "PR", 1.0), ("fr", "FR", 1.0))):
        ax = fig.add_subplot(1, 3, i + 1)
        ours = [float(row[key]) * factor for row in rows]
        ref = [paper.get(str(row["label"]), {}).get(key, math.nan) * factor for row in rows]
        ax.bar(x - 0.2, ours, width=0.4, label="this project")
        ax.bar(x + 0.2, ref, width=0.4, color="none", edgecolor="0.3", hatch="//", label="paper")
        ax.set_xticks(x, [str(row["run"]) for row in rows], rotation=45, ha="right")
        ax.set_title(name)
        ax.grid(axis="y", alpha=0.3)
    fig.legend(*fig.axes[0].get_legend_handles_labels(), loc="upper center", ncol=2, bbox_to_anchor=(0.5, 1.06))
    fig.tight_layout()
    return _save(fig, path)
