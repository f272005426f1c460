"""Run management: nothing a user types may cost a run its history.

One tiny CPU run (smoke recipe, 3 epochs, a checkpoint each) is trained once per module; every
test works on a copy of it. Subprocess tests (a second trainer, SIGTERM) have timeouts.
"""

import csv
import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from forcegrip_rl.recipes import ppo
from forcegrip_rl.recipes.config import load_config
from forcegrip_rl.runs import (
    CheckpointError,
    CSVLog,
    GracefulStop,
    RunDirectory,
    RunLockedError,
    StopNow,
    load_checkpoint,
    save_checkpoint,
    strict_json,
)

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "recipes" / "smoke.toml"
PY_ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}


def snapshot(run_dir):
    """Every file of a run directory (but the lock's holder description) and its bytes."""
    return {
        str(p.relative_to(run_dir)): p.read_bytes()
        for p in sorted(Path(run_dir).rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def log_epochs(run_dir):
    with open(Path(run_dir) / "log.csv", newline="") as f:
        return [int(r["epoch"]) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished 3-epoch smoke run with checkpoints 1, 2, 3 (never written to by the tests)."""
    root = tmp_path_factory.mktemp("runs")
    cfg = load_config(SMOKE, [f"run.root={str(root)!r}", "run.progress=false", "run.epochs=3"])
    return Path(ppo.train(cfg)["run_dir"])


@pytest.fixture
def run_copy(trained, tmp_path):
    """A copy of ``trained`` that is a run of its own (its run.json names it), not a fork."""
    dst = tmp_path / "runs" / "smoke"
    shutil.copytree(trained, dst)
    run = RunDirectory(dst)
    run.write_identity({**run.read_identity(), "path": str(dst.resolve())})
    return dst


def error_line(err):
    """The one "error: ..." line of a CLI's stderr (every other line must be a note)."""
    lines = err.strip().splitlines()
    assert [line for line in lines if not line.startswith("note: ")] == lines[-1:], err
    assert lines[-1].startswith("error: "), err
    return lines[-1]


# ----------------------------------------------------------------------------- resume
@pytest.mark.parametrize(
    "change",
    [
        "env.curriculum=C3",
        "env.schedule=[2, 2]",
        "model.trunk_widths=[16]",
        "run.seed=5",
        "world_size",  # checkpoint written by another number of ranks
        "model_state",  # a checkpoint whose weights do not fit the network (found after the env is built)
    ],
)
def test_failed_resume_leaves_the_run_byte_identical(run_copy, change, capsys):
    overrides = ["--set", "run.epochs=5"]
    if change in ("world_size", "model_state"):
        latest = run_copy / "checkpoints" / "epoch_000003.pt"
        state = torch.load(latest, weights_only=False)
        if change == "world_size":
            state["world_size"] = 2
        else:
            state["model"].pop(next(iter(state["model"])))
        torch.save(state, latest)
    else:
        overrides += ["--set", change]
    before = snapshot(run_copy)
    assert ppo.main(["--resume", str(run_copy), *overrides]) == 2
    error_line(capsys.readouterr().err)
    assert snapshot(run_copy) == before


def test_resuming_a_copy_forks_it_and_leaves_the_original_untouched(trained, tmp_path, monkeypatch, capsys):
    run_copy = tmp_path / "copies" / "smoke"
    shutil.copytree(trained, run_copy)
    before = snapshot(trained)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # from another working directory, by a relative path
    assert ppo.main(["--resume", os.path.relpath(run_copy, elsewhere), "--set", "run.epochs=4"]) == 0
    assert "is a copy of" in capsys.readouterr().err
    assert snapshot(trained) == before
    assert (run_copy / "checkpoints" / "epoch_000004.pt").is_file() and log_epochs(run_copy) == [1, 2, 3, 4]
    original, fork = RunDirectory(trained).read_identity(), RunDirectory(run_copy).read_identity()
    assert fork["id"] != original["id"] and fork["forked_from"]["id"] == original["id"]
    assert fork["path"] == str(run_copy.resolve())
    assert not list(elsewhere.iterdir())  # nothing written where the command ran


def test_resume_from_an_older_checkpoint_file_is_refused(run_copy, capsys):
    before = snapshot(run_copy)
    assert ppo.main(["--resume", str(run_copy / "checkpoints" / "epoch_000002.pt")]) == 2
    assert "not the latest checkpoint" in capsys.readouterr().err
    assert snapshot(run_copy) == before


def test_an_unreadable_run_json_is_kept_and_noted_on_resume(run_copy, capsys):
    """The run continues under a new id (its wandb run too); the damaged file is not deleted."""
    (run_copy / "run.json").write_text("{{{")
    assert ppo.main(["--resume", str(run_copy), "--set", "run.epochs=4"]) == 0
    (kept,) = run_copy.glob("run.json.*.corrupt")
    assert kept.read_text() == "{{{" and kept.name in capsys.readouterr().err
    assert RunDirectory(run_copy).read_identity()["path"] == str(run_copy.resolve())


def test_resume_from_a_checkpoint_named_for_another_epoch_is_refused(run_copy, capsys):
    """An older checkpoint copied under a later name would retrain, and overwrite, the epochs after it."""
    shutil.copy(run_copy / "checkpoints" / "epoch_000001.pt", run_copy / "checkpoints" / "epoch_000009.pt")
    before = snapshot(run_copy)
    assert ppo.main(["--resume", str(run_copy), "--set", "run.epochs=5"]) == 2
    assert "epoch_000009.pt holds epoch 1" in capsys.readouterr().err
    assert snapshot(run_copy) == before


def test_corrupt_newest_checkpoint_resumes_from_the_previous_one(trained, run_copy, capsys):
    newest = run_copy / "checkpoints" / "epoch_000003.pt"
    cut = newest.read_bytes()[: newest.stat().st_size // 2]
    newest.write_bytes(cut)
    earlier = run_copy / "checkpoints" / "epoch_000003.pt.corrupt"
    earlier.write_bytes(b"set aside by an earlier resume")
    assert ppo.main(["--resume", str(run_copy)]) == 0
    err = capsys.readouterr().err
    assert "epoch_000003.pt" in err and "using epoch_000002.pt" in err
    assert (run_copy / "checkpoints" / "epoch_000003.pt.corrupt-1").read_bytes() == cut  # set aside, not lost
    assert earlier.read_bytes() == b"set aside by an earlier resume"  # nor the earlier one
    assert log_epochs(run_copy) == [1, 2, 3]
    # epoch 2 is a periodic checkpoint and the config is unchanged: epoch 3 is trained again bit-exactly
    redone, original = load_checkpoint(newest), load_checkpoint(trained / "checkpoints" / "epoch_000003.pt")
    for key, value in original["model"].items():
        assert torch.equal(value, redone["model"][key]), key


def test_wandb_is_one_run_per_directory_without_repeated_steps(run_copy, monkeypatch):
    calls = []

    class FakeRun:
        def __init__(self, run_id):
            self.call = {"id": run_id, "steps": []}
            calls.append(self.call)

        def log(self, values, step):
            self.call["steps"].append(step)

        def finish(self):
            pass

    monkeypatch.setattr(ppo, "init_wandb", lambda run_dir, run_id, **kw: FakeRun(run_id))
    (run_copy / "checkpoints" / "epoch_000003.pt").unlink()  # killed after logging epoch 3, before its checkpoint
    assert ppo.main(["--resume", str(run_copy), "--set", "run.epochs=4"]) == 0
    assert calls == [{"id": RunDirectory(run_copy).read_identity()["id"], "steps": [4]}]  # 3 was logged already
    assert log_epochs(run_copy) == [1, 2, 3, 4]


# ----------------------------------------------------------------------------- lock
def test_a_second_trainer_on_a_locked_run_fails_at_once(run_copy):
    with RunDirectory(run_copy).locked():
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "forcegrip_rl.recipes.ppo", "--resume", str(run_copy), "--set", "run.epochs=9"],
            capture_output=True,
            text=True,
            env=PY_ENV,
            timeout=300,
            check=False,
        )
        elapsed = time.monotonic() - t0
        before = snapshot(run_copy)
    assert proc.returncode == 2, proc.stderr
    assert f"in use by pid {os.getpid()}" in proc.stderr and "Traceback" not in proc.stderr
    assert elapsed < 120  # no env was built
    assert snapshot(run_copy) == before


HOLD_LOCK = """import sys, time
from forcegrip_rl.runs import RunDirectory
with RunDirectory(sys.argv[1]).locked():
    print("locked", flush=True)
    time.sleep(600)
"""


def test_the_lock_of_a_killed_holder_is_free(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(tmp_path / "run")],
        stdout=subprocess.PIPE,
        text=True,
        env=PY_ENV,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with (
            pytest.raises(RunLockedError, match=f"in use by pid {holder.pid}"),
            RunDirectory(tmp_path / "run").locked(),
        ):
            pass
    finally:
        holder.kill()
        holder.wait(timeout=30)
    with RunDirectory(tmp_path / "run").locked():  # kill -9 leaves no stale lock
        pass


# ----------------------------------------------------------------------------- stops
def test_sigterm_stops_at_the_end_of_the_epoch_with_a_resumable_checkpoint(tmp_path):
    cmd = [sys.executable, "-m", "forcegrip_rl.recipes.ppo", str(SMOKE), "--set", f"run.root={str(tmp_path)!r}"]
    cmd += ["--set", "run.epochs=1000", "--set", "run.checkpoint_every=1000", "--set", "run.progress=false"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=PY_ENV)
    run_dir = tmp_path / "smoke"
    try:
        deadline = time.monotonic() + 300
        while not ((run_dir / "log.csv").is_file() and len(log_epochs(run_dir)) >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    epochs = log_epochs(run_dir)
    stopped = epochs[-1]
    assert f"stopped by SIGTERM after epoch {stopped}" in out
    assert load_checkpoint(run_dir)["epoch"] == stopped and epochs == list(range(1, stopped + 1))
    # quiet by default: no Warp banner, module-load lines or CUDA-driver warning
    assert "Module " not in out + err and "Warp CUDA warning" not in err and "initialized" not in out + err
    assert ppo.main(["--resume", str(run_dir), "--stop-at", str(stopped + 1)]) == 0
    assert load_checkpoint(run_dir)["epoch"] == stopped + 1


def test_first_signal_asks_to_stop_second_stops_at_once():
    previous = signal.getsignal(signal.SIGINT)
    with GracefulStop() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested == "SIGINT" and stop.exit_code == 130
        with pytest.raises(StopNow):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler runs at the next bytecode
    assert signal.getsignal(signal.SIGINT) is previous


def test_non_finite_training_stops_and_keeps_the_last_good_checkpoint(run_copy, capsys):
    assert ppo.main(["--print-config", "--set", "ppo.lr=inf"]) == 2  # infinite is rejected up front
    assert "ppo.lr must be finite" in capsys.readouterr().err
    resume = ["--resume", str(run_copy), "--set", "ppo.lr=1e30", "--set", "ppo.lr_schedule='constant'"]
    assert ppo.main([*resume, "--set", "run.epochs=6"]) == 1
    err = error_line(capsys.readouterr().err)
    assert "non-finite" in err and "epoch_000003.pt" in err
    latest = load_checkpoint(run_copy)
    assert latest["epoch"] == 3 and not (run_copy / "checkpoints" / "epoch_000004.pt").exists()
    assert all(t.isfinite().all() for t in latest["model"].values() if t.is_floating_point())


# ----------------------------------------------------------------------------- files
def test_a_full_disk_while_checkpointing_leaves_the_previous_checkpoint(run_copy, monkeypatch):
    before = snapshot(run_copy)

    def full(obj, f):
        f.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(CheckpointError, match="No space left"):
        save_checkpoint(run_copy / "checkpoints" / "epoch_000004.pt", {"x": 1})
    with pytest.raises(CheckpointError, match="No space left"):
        save_checkpoint(run_copy / "checkpoints" / "epoch_000003.pt", {"x": 1})  # over an existing one

    def zip_writer_full(obj, f):  # torch's zip writer turns the OSError into a RuntimeError
        f.write(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 605440 vs 605328")

    monkeypatch.setattr(torch, "save", zip_writer_full)
    with pytest.raises(CheckpointError, match="unexpected pos"):
        save_checkpoint(run_copy / "checkpoints" / "epoch_000004.pt", {"x": 1})
    assert snapshot(run_copy) == before  # no partial or temporary file left


def test_csv_log_drops_a_torn_row_and_restarts_atomically(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("epoch,reward\n1,0.5\n2,0.6\n3,0.")  # killed in the middle of row 3
    log = CSVLog(path)
    assert log.last_epoch == 2
    assert log.restart(1) == [2]
    assert path.read_text() == "epoch,reward\n1,0.5\n"
    assert log.kept_as.read_text() == "epoch,reward\n1,0.5\n2,0.6\n3,0."  # a lost line: the file as it was
    log.append({"epoch": 2, "reward": 0.7, "new_stat": 1.0})  # a new column extends the header
    assert path.read_text().splitlines() == ["epoch,reward,new_stat", "1,0.5,", "2,0.7,1.0"]


def test_csv_log_keeps_the_file_as_it_was_before_losing_rows(tmp_path):
    """A malformed row, or a restart that keeps no row (a run that never checkpointed, started over),
    deletes no history: the file as it was stays beside the log."""
    path = tmp_path / "log.csv"
    original = "epoch,reward\n1,0.5\n2\n3,0.7\n"  # row 2 lost a cell
    path.write_text(original)
    log = CSVLog(path)
    assert log.unreadable == 1 and [r["epoch"] for r in log.rows] == ["1", "3"]
    assert log.restart(3) == [] and log.kept_as.read_text() == original
    path.write_text(original)
    first = log.kept_as
    log = CSVLog(path)
    assert log.restart(0) == [1, 3] and not path.exists()
    assert log.kept_as != first and log.kept_as.read_text() == original
    path.write_text("epoch,reward\n1,0.5\n2,0.6\n")
    log = CSVLog(path)
    assert log.restart(1) == [2] and log.kept_as is None  # rows after the checkpoint: trained again
    path.write_text("epoch,rew")  # killed while writing the header: no header, kept before removal
    log = CSVLog(path)
    assert log.fields is None and log.unreadable == 1
    assert log.restart(0) == [] and log.kept_as.read_text() == "epoch,rew"


def test_strict_json_has_no_nan():
    assert strict_json({"r": float("nan"), "x": [1.0, float("inf")], "n": 3}) == {"r": None, "x": [1.0, None], "n": 3}


def test_evaluate_default_episodes_suit_each_mode(trained, tmp_path, monkeypatch):
    """1000 episodes in all for Table 2, 64 per level for the can squeeze (not 1000 x 11 levels)."""
    from forcegrip_rl.recipes import evaluate
    from forcegrip_rl.recipes.config import ConfigError

    asked = {}

    def record(mode):
        def run(checkpoint, episodes, **kwargs):
            asked[mode] = episodes
            raise ConfigError("recorded")  # stop before any rollout

        return run

    monkeypatch.setattr(evaluate, "evaluate", record("table2"))
    monkeypatch.setattr(evaluate, "can_squeeze", record("can_squeeze"))
    args = ["--checkpoint", str(trained), "--device", "cpu", "--out", str(tmp_path)]
    assert evaluate.main(args) == 2 and evaluate.main([*args, "--can-squeeze"]) == 2
    assert asked == {"table2": 1000, "can_squeeze": 64}
    assert evaluate.main([*args, "--can-squeeze", "--episodes", "5"]) == 2 and asked["can_squeeze"] == 5


def test_can_squeeze_json_is_strict(trained, tmp_path, monkeypatch):
    from forcegrip_rl.recipes import evaluate

    monkeypatch.setattr(evaluate, "pearson_r", lambda u, grip: float("nan"))  # e.g. a policy that never grips
    out = tmp_path / "eval"
    args = ["--checkpoint", str(trained), "--can-squeeze", "--levels", "2", "--episodes", "1", "--device", "cpu"]
    assert evaluate.main([*args, "--out", str(out), "--no-progress"]) == 0
    text = (out / "can_squeeze_epoch000003.json").read_text()
    assert "NaN" not in text and '"pearson_r": null' in text


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "module, args, message",
    [
        ("evaluate", ["--checkpoint", "x", "--num-envs", "-3"], "--num-envs: must be >= 1"),
        ("evaluate", ["--checkpoint", "x", "--can-squeeze", "--settle-steps", "-5"], "--settle-steps: must be >= 0"),
        ("evaluate", ["--checkpoint", "x", "--episodes", "0"], "--episodes: must be >= 1"),
        ("curves", ["runs/x", "--smooth", "-3"], "--smooth: must be >= 1"),
        ("ppo", ["--stop-at", "-1"], "--stop-at: must be >= 1"),
        ("play", ["--policy", "x", "--seconds", "nan"], "--seconds: must be a finite number > 0"),
        ("play", ["--policy", "x", "--worlds", "0"], "--worlds: must be >= 1"),
        ("export", ["--checkpoint", "x", "--opset", "0"], "--opset: must be >= 7"),
        ("view", ["--policy", "x", "--port", "99999"], "--port: must be <= 65535"),
        ("view", ["--policy", "x", "--trigger", "1.5"], "--trigger: must be <= 1"),
    ],
)
def test_clis_reject_impossible_numbers(module, args, message, capsys):
    main = __import__(f"forcegrip_rl.recipes.{module}", fromlist=["main"]).main
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_bad_paths_are_one_line_errors_before_any_work(trained, tmp_path, capsys, monkeypatch):
    from forcegrip_rl.recipes import curves, evaluate

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    monkeypatch.setattr(evaluate, "evaluate", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    assert evaluate.main(["--checkpoint", str(trained), "--out", str(a_file), "--episodes", "1"]) == 2
    assert "cannot use" in capsys.readouterr().err  # before the evaluation, not after it
    assert ppo.main([str(SMOKE), "--set", f"run.root={str(a_file)!r}"]) == 2
    assert "cannot create run directory" in capsys.readouterr().err
    binary = tmp_path / "recipe.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    assert ppo.main([str(binary), "--print-config"]) == 2
    assert "not a text" in capsys.readouterr().err
    assert curves.main([str(trained), "--column", "bogus", "--out", str(tmp_path / "c.png")]) == 2
    err = error_line(capsys.readouterr().err)
    assert "no column 'bogus'" in err and "reward" in err


def test_play_profile_with_a_header_row(tmp_path):
    from forcegrip_rl.recipes.play import trigger_profile

    f = tmp_path / "recorded.csv"
    f.write_text("time_s,trigger\n0.0,0.25\n0.033,0.5\n")
    assert trigger_profile(str(f), 1).tolist() == [0.25, 0.5]
    f.write_text("u\n0.1\nx\n")
    with pytest.raises(ValueError, match="recorded.csv:3: not a number"):
        trigger_profile(str(f), 1)


def test_cpu_runs_of_gpu_sized_recipes(capsys):
    from forcegrip_rl.recipes.config import resolve_device_defaults

    cfg = resolve_device_defaults(load_config(ROOT / "recipes" / "c1.toml"), torch.device("cpu"))
    assert cfg.run.epochs == 30  # the CPU default, not 2400
    ppo._cpu_cost_note(resolve_device_defaults(load_config(None, ["run.epochs=2400"]), torch.device("cpu")), 2400)
    assert "614,400 agent steps" in capsys.readouterr().err


def test_verbose_brings_warp_output_back():
    code = "from forcegrip_rl.runs import quiet_warp; quiet_warp(verbose=True)"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=PY_ENV, timeout=120, check=False
    )
    assert proc.returncode == 0 and "initialized" in proc.stdout + proc.stderr


def test_temporaries_of_a_killed_write_are_removed_on_resume(run_copy, capsys):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    stale = run_copy / "checkpoints" / f".epoch_000004.pt.tmp-{dead_pid}"
    stale.write_bytes(b"half a checkpoint")
    live = run_copy / f".table.md.tmp-{os.getppid()}"  # a process that still runs: its write is its own
    live.write_bytes(b"in progress")
    assert ppo.main(["--resume", str(run_copy), "--set", "run.epochs=4"]) == 0
    assert not stale.exists() and stale.name in capsys.readouterr().err
    assert live.read_bytes() == b"in progress"
    assert (run_copy / "checkpoints" / "epoch_000004.pt").is_file()
