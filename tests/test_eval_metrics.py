"""Evaluation metrics and plots on hand-made rollouts with known answers (no env needed)."""

import json
import math
from pathlib import Path

import pytest
import torch

from forcegrip_rl.eval.metrics import (
    can_squeeze_points,
    episode_index,
    episode_success_ratio,
    finished_mask,
    mean_over_finished,
    pearson_r,
    step_in_episode,
    table2_metrics,
)
from forcegrip_rl.eval.plots import can_squeeze_figure, training_curves
from forcegrip_rl.recipes.evaluate import markdown_table

# Three envs, seven decisions. Episode ends (done) and terminations:
#   env 0: episode A = t0..2 terminated, episode B = t3..5 time limit, t6 unfinished
#   env 1: one unfinished episode
#   env 2: t0 terminated, t1..2 time limit, t3 terminated, t4..6 time limit
DONE = torch.tensor([[0, 0, 1, 0, 0, 1, 0], [0, 0, 0, 0, 0, 0, 0], [1, 0, 1, 1, 0, 0, 1]], dtype=torch.bool)
TERM = torch.tensor([[0, 0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 1, 0, 0, 0]], dtype=torch.bool)


def test_episode_bookkeeping():
    assert episode_index(DONE).tolist() == [[0, 0, 0, 1, 1, 1, 2], [0] * 7, [0, 1, 1, 2, 3, 3, 3]]
    assert step_in_episode(DONE).tolist() == [[0, 1, 2, 0, 1, 2, 0], [0, 1, 2, 3, 4, 5, 6], [0, 0, 1, 0, 0, 1, 2]]
    assert finished_mask(DONE).tolist() == [[True] * 6 + [False], [False] * 7, [True] * 7]
    assert finished_mask(DONE, max_episodes=1).tolist() == [[True] * 3 + [False] * 4, [False] * 7, [True] + [False] * 6]


def test_esr():
    # 6 finished episodes, 3 reached the time limit.
    assert episode_success_ratio(DONE, TERM) == pytest.approx(0.5)
    # First episode of each env only: env 0 terminated, env 2 terminated.
    assert episode_success_ratio(DONE, TERM, max_episodes=1) == 0.0
    # Per-env quota: env 0 two episodes (1 success), env 2 three (1 success).
    quota = torch.tensor([[2], [5], [3]])
    assert episode_success_ratio(DONE, TERM, max_episodes=quota) == pytest.approx(2 / 5)
    # (N, T, 1) input is accepted; no finished episode gives NaN.
    assert episode_success_ratio(DONE.unsqueeze(-1), TERM.unsqueeze(-1)) == pytest.approx(0.5)
    assert math.isnan(episode_success_ratio(torch.zeros(2, 4, dtype=torch.bool), torch.zeros(2, 4, dtype=torch.bool)))


def test_per_step_means_over_finished_episodes():
    values = torch.arange(21, dtype=torch.float32).reshape(3, 7)
    # Finished decisions: env 0 t0..5 (0..5) and all of env 2 (14..20).
    expected = (sum(range(6)) + sum(range(14, 21))) / 13
    assert mean_over_finished(values, DONE) == pytest.approx(expected)
    fr = torch.full((3, 7, 1), 0.25)
    pr = torch.full((3, 7, 1), 0.75)
    m = table2_metrics(fr, pr, DONE.unsqueeze(-1), TERM.unsqueeze(-1))
    assert m == {
        "esr": pytest.approx(0.5),
        "pr": pytest.approx(0.75),
        "fr": pytest.approx(0.25),
        "episodes": 6,
        "decisions": 13,
    }


def test_per_step_mean_weights_long_episodes_more():
    # Episode 1: 1 decision, reward 1. Episode 2: 3 decisions, reward 0. Per-step mean = 1/4, not 1/2.
    done = torch.tensor([[1, 0, 0, 1]], dtype=torch.bool)
    assert mean_over_finished(torch.tensor([[1.0, 0.0, 0.0, 0.0]]), done) == pytest.approx(0.25)


def test_pearson_r():
    x = torch.tensor([0.0, 1.0, 2.0, 3.0])
    assert pearson_r(x, 3 * x + 1) == pytest.approx(1.0)
    assert pearson_r(x, -x) == pytest.approx(-1.0)
    assert pearson_r(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 3.0, 2.0])) == pytest.approx(0.5)
    assert math.isnan(pearson_r(x, torch.ones(4)))
    with pytest.raises(ValueError):
        pearson_r(x, x[:3])


def test_can_squeeze_reduction():
    trigger = torch.tensor([[0.2] * 7, [0.5] * 7, [0.9] * 7])
    grip = torch.arange(21, dtype=torch.float32).reshape(3, 7)
    u, g = can_squeeze_points(trigger, grip, DONE, settle_steps=1)
    # env 0: episodes t0..2 -> t1,t2 ; t3..5 -> t4,t5. env 1 unfinished. env 2: t0 and t3 too short,
    # t1..2 -> t2 ; t4..6 -> t5,t6.
    assert u.tolist() == pytest.approx([0.2, 0.2, 0.9, 0.9])
    assert g.tolist() == pytest.approx([1.5, 4.5, 16.0, 19.5])
    u1, g1 = can_squeeze_points(trigger, grip, DONE, settle_steps=0, max_episodes=1)
    assert u1.tolist() == pytest.approx([0.2, 0.9]) and g1.tolist() == pytest.approx([1.0, 14.0])


def test_plots_write_pngs(tmp_path):
    u = torch.linspace(0, 1, 11)
    png = can_squeeze_figure(u, 10 * u + 0.1 * torch.randn(11), tmp_path / "can.png", r=0.99)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    logs = {}
    for label, level in (("C1", 1.0), ("PR-off", 0.4)):
        path = tmp_path / f"{label}.csv"
        path.write_text("epoch,reward,phase\n" + "".join(f"{e},{level * e / 10},P1\n" for e in range(1, 11)))
        logs[label] = path
    curves = training_curves(logs, tmp_path / "curves.png", scale={"PR-off": 2.0}, smooth=3)
    assert curves.stat().st_size > 0
    with pytest.raises(ValueError, match="columns"):
        training_curves(logs, tmp_path / "bad.png", column="missing")


def test_markdown_table():
    result = {
        "epoch": 2400,
        "episodes": 1000,
        "label": "C1",
        "esr": 0.8,
        "pr": 0.6,
        "fr": 0.5,
        "paper": {"esr": 0.813, "pr": 0.635, "fr": 0.607},
    }
    table = markdown_table(result)
    assert "| ESR (%) | 80.00 | 81.30 |" in table
    assert "| FR | 0.500 | 0.607 |" in table
    assert "1000 episodes, P3)" in markdown_table({**result, "stage": "P3"})  # the conditions it ran in


def test_curves_cli_writes_png(tmp_path):
    from forcegrip_rl.recipes.curves import main as curves_main

    for name, offset in (("c1", 0.0), ("pr_off", 0.1)):
        run = tmp_path / name
        run.mkdir()
        rows = "\n".join(f"{e},{offset + 0.01 * e}" for e in range(1, 31))
        (run / "log.csv").write_text("epoch,reward\n" + rows + "\n")
    out = tmp_path / "curves.png"
    assert curves_main([str(tmp_path / "c1"), str(tmp_path / "pr_off"), "--out", str(out), "--smooth", "5"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert curves_main([str(tmp_path / "missing")]) == 2


def test_curves_double_the_reward_of_runs_trained_without_the_proximity_term(tmp_path, monkeypatch):
    """By the run's config, not its directory's name, and only the reward column."""
    from forcegrip_rl.recipes import curves

    seen = []
    monkeypatch.setattr(curves, "training_curves", lambda logs, out, **kw: seen.append(kw["scale"]) or Path(out))
    configs = {"c1": "", "ablation_a": "[env]\nproximity_reward = false\n", "pr_off": None}
    for name, config in configs.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "log.csv").write_text("epoch,reward,esr\n1,0.5,0.1\n2,0.6,0.2\n")
        if config is not None:
            (tmp_path / name / "config.toml").write_text(config)
    runs = [str(tmp_path / name) for name in configs]
    assert curves.main([*runs, "--out", str(tmp_path / "c.png")]) == 0
    assert curves.main([*runs, "--out", str(tmp_path / "c.png"), "--column", "esr"]) == 0
    assert seen == [{"ablation_a": 2.0}, {}]


def test_curves_read_the_rows_training_resumes_from(tmp_path):
    """A log cut short mid-row (a kill during its write), epochs in no order and a repeated epoch:
    the curve has one point per epoch in order, the last row of each; a text column or a log with no
    row is a clear error naming the file."""
    from forcegrip_rl.eval.plots import read_log

    log = tmp_path / "log.csv"
    log.write_text("epoch,reward,phase\n2,0.2,P1\n1,0.1,P1\n2,0.25,P1\n3,,P1\n4,0.4,P1\n1")  # torn "1.." row
    epochs, values = read_log(log, "reward")
    assert epochs == [1.0, 2.0, 3.0, 4.0] and values[:2] == [0.1, 0.25] and math.isnan(values[2])
    with pytest.raises(ValueError, match=r"log.csv: column 'phase' is not a number at epoch 1"):
        read_log(log, "phase")
    (tmp_path / "empty.csv").write_text("epoch,reward\n")
    with pytest.raises(ValueError, match="empty.csv has no complete row"):
        read_log(tmp_path / "empty.csv", "reward")


def test_smoothed_curves_skip_the_epochs_without_a_value():
    """episode_return is NaN in an epoch where no episode ended: the moving average is over the
    values there are, NaN only where a whole window has none."""
    from forcegrip_rl.eval.plots import _moving_average

    y = torch.tensor([1.0, math.nan, 3.0, math.nan, math.nan, math.nan, 7.0], dtype=torch.float64)
    out = _moving_average(y, 3)
    assert out[:3].tolist() == [2.0, 3.0, 3.0] and math.isnan(out[3]) and out[4] == 7.0


def test_curves_cli_names_the_current_folder_and_writes_where_it_says(tmp_path, monkeypatch, capsys):
    """``curves .`` labels the run by the folder's name; ``--out`` without a suffix prints the PNG
    matplotlib writes (``.png`` added)."""
    from forcegrip_rl.recipes import curves

    run = tmp_path / "c4"
    run.mkdir()
    (run / "log.csv").write_text("epoch,reward\n1,0.5\n")
    monkeypatch.chdir(run)
    seen = []
    real = curves.training_curves
    monkeypatch.setattr(
        curves, "training_curves", lambda logs, out, **kw: seen.append(list(logs)) or real(logs, out, **kw)
    )
    assert curves.main([".", "--out", str(tmp_path / "noext")]) == 0
    assert seen == [["C4"]]
    printed = Path(capsys.readouterr().out.strip())
    assert printed == tmp_path / "noext.png" and printed.read_bytes()[:4] == b"\x89PNG"


def _table2_eval(folder: Path, epoch: int, label: str, esr: float, r: float | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    result = {"label": label, "epoch": epoch, "episodes": 2048, "esr": esr, "pr": 0.6, "fr": 0.5, "stage": "P3"}
    (folder / f"table2_epoch{epoch:06d}.json").write_text(json.dumps(result))
    if r is not None:
        (folder / f"can_squeeze_epoch{epoch:06d}.json").write_text(json.dumps({"epoch": epoch, "pearson_r": r}))


def test_table2_of_runs_takes_each_runs_evaluation_at_the_same_budget(tmp_path, capsys):
    from forcegrip_rl.recipes.table2 import main as table2_main

    _table2_eval(tmp_path / "c4" / "eval", 100, "C4", 0.50)
    _table2_eval(tmp_path / "c4" / "eval", 236, "C4", 0.70)
    _table2_eval(tmp_path / "c4" / "eval", 400, "C4", 0.90)
    _table2_eval(tmp_path / "c1", 236, "C1", 0.97, r=0.99)  # a folder of evaluations (evaluate --out)
    _table2_eval(tmp_path / "c1", 300, "C1", 0.98)
    out = tmp_path / "table2.md"
    png = tmp_path / "table2.png"
    args = [str(tmp_path / "c4"), str(tmp_path / "c1"), "--epoch", "250", "--out", str(out), "--png", str(png)]
    assert table2_main(args) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = out.read_text().splitlines()
    assert capsys.readouterr().out.splitlines() == lines
    # the paper's order (C1 before C4), each run at its latest evaluation at or before epoch 250, the can
    # squeeze only where that epoch has one
    assert lines[2] == "| c1 | C1 | 236 | 2048 | 97.00 (81.30) | 0.600 (0.635) | 0.500 (0.607) | 0.990 (0.884) |"
    assert lines[3] == "| c4 | C4 | 236 | 2048 | 70.00 (75.33) | 0.600 (0.589) | 0.500 (0.123) | - |"
    assert table2_main([str(tmp_path / "c4")]) == 0
    assert "| c4 | C4 | 400 |" in capsys.readouterr().out  # default: the latest
    assert table2_main([str(tmp_path / "c4"), "--epoch", "99"]) == 2
    assert "no table2_epochNNNNNN.json at or before epoch 99" in capsys.readouterr().err
