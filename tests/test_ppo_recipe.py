"""PPO recipe and evaluation end to end.

The CLI and checkpoint-error tests need no env. The others run the real environment
(``forcegrip_rl.envs.make_env``) on CPU with tiny networks; they fail until that package exists.
"""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from forcegrip_rl.recipes.config import ConfigError, load_config
from forcegrip_rl.recipes.evaluate import main as evaluate_main
from forcegrip_rl.recipes.ppo import main, train
from forcegrip_rl.runs import CheckpointError, find_checkpoint, load_checkpoint

SMOKE = Path(__file__).resolve().parents[1] / "recipes" / "smoke.toml"


def smoke_config(tmp_path, *overrides):
    return load_config(SMOKE, [f"run.root={tmp_path}", "run.progress=false", *overrides])


def read_log(run_dir):
    with open(Path(run_dir) / "log.csv", newline="") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------- no env needed
def test_cli_help():
    out = subprocess.run([sys.executable, "-m", "forcegrip_rl.recipes.ppo", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--resume" in out.stdout
    out = subprocess.run(
        [sys.executable, "-m", "forcegrip_rl.recipes.evaluate", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "--can-squeeze" in out.stdout
    for module, option in (("export", "--opset"), ("play", "--profile")):
        out = subprocess.run(
            [sys.executable, "-m", f"forcegrip_rl.recipes.{module}", "--help"], capture_output=True, text=True
        )
        assert out.returncode == 0 and option in out.stdout, out.stderr


def test_missing_and_corrupt_checkpoints_raise_clear_errors(tmp_path, capsys):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        find_checkpoint(tmp_path)
    corrupt = tmp_path / "checkpoints" / "epoch_000001.pt"
    corrupt.parent.mkdir()
    corrupt.write_bytes(b"\x00not a torch file")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(tmp_path)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(1)}, foreign)
    with pytest.raises(CheckpointError, match="not a forcegrip-ppo"):
        load_checkpoint(foreign)
    assert main(["--resume", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    never = tmp_path / "never"  # a run stopped before its first checkpoint
    never.mkdir()
    (never / "log.csv").write_text("epoch,reward\n1,0.5\n")
    assert main(["--resume", str(never)]) == 2
    assert "never saved a checkpoint" in capsys.readouterr().err
    assert (never / "log.csv").read_text() == "epoch,reward\n1,0.5\n"


# ----------------------------------------------------------------------------- real env
def test_smoke_recipe_trains_logs_and_checkpoints(tmp_path):
    result = train(smoke_config(tmp_path))
    run_dir = Path(result["run_dir"])
    rows = read_log(run_dir)
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert [r["phase"] for r in rows] == ["P1", "P2"]  # smoke schedule [1, 1]
    for key in ("reward", "force_reward", "proximity_reward", "esr", "sps", "lr", "loss_objective"):
        assert key in rows[0]
    assert int(rows[-1]["agent_steps"]) == 2 * 4 * 8
    ckpt = load_checkpoint(run_dir)
    assert ckpt["epoch"] == 2 and Path(ckpt["path"]).name == "epoch_000002.pt"
    for key in ("model", "optimizer", "lr_scheduler", "curriculum", "rng", "config"):
        assert key in ckpt
    assert ckpt["rng"]["env"] is not None, "env must expose get_rng_state() for exact resume"
    assert any(k.endswith("stats.hand.mean") for k in ckpt["model"])  # normalizer is checkpointed
    assert (run_dir / "config.toml").is_file()


def test_resume_equals_uninterrupted(tmp_path):
    common = ["run.epochs=4", "run.checkpoint_every=2", "run.reset_every=2", "env.schedule=[2, 1]"]
    full = train(smoke_config(tmp_path, "run.name=full", *common))
    cfg = smoke_config(tmp_path, "run.name=split", *common)
    first = train(cfg, stop_at=2)
    assert first["epoch"] == 2
    resumed = train(cfg, resume=first["run_dir"])
    a, b = load_checkpoint(full["checkpoint"]), load_checkpoint(resumed["checkpoint"])
    assert a["epoch"] == b["epoch"] == 4 and a["agent_steps"] == b["agent_steps"]
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert [r["reward"] for r in read_log(full["run_dir"])] == [r["reward"] for r in read_log(resumed["run_dir"])]


def test_envs_reset_every_reset_every_epochs_not_at_every_checkpoint(tmp_path, monkeypatch):
    from forcegrip_rl.envs.transformed_env import ForceGripTransformedEnv

    full_resets = []
    original = ForceGripTransformedEnv.reset

    def counting_reset(self, tensordict=None, **kwargs):
        if tensordict is None:
            full_resets.append(1)
        return original(self, tensordict, **kwargs)

    monkeypatch.setattr(ForceGripTransformedEnv, "reset", counting_reset)
    train(smoke_config(tmp_path, "run.name=rare", "run.epochs=4", "run.checkpoint_every=1", "run.reset_every=3"))
    assert len(full_resets) == 2  # the process's first epoch and epoch 3, not the checkpoints 1, 2, 4
    assert len(list((tmp_path / "rare" / "checkpoints").glob("epoch_*.pt"))) >= 1


def test_refuses_to_overwrite_a_run(tmp_path):
    cfg = smoke_config(tmp_path, "run.epochs=1")
    train(cfg)
    with pytest.raises(ConfigError, match="already holds checkpoints"):
        train(cfg)


EASY_ENV = (
    "env.sim={hold_time=3.0, initial_noise_deg=0.0, initial_pose='open', object={types=['sphere'], "
    "fixed_size=[0.03, 0.03, 0.03], random_rotation=false, offset_min=[0.0, 0.0, 0.0], offset_max=[0.0, 0.0, 0.0], "
    "palm_clearance_y=-0.04}}"
)


def test_training_improves_reward(tmp_path):
    """An easy, deterministic CPU setting: one held sphere, the trigger fixed at 0.1 (target 1 kgf),
    16-decision episodes. From an open hand r_f = exp(-1) = 0.37; closing on the sphere raises it."""
    cfg = smoke_config(
        tmp_path,
        "run.epochs=30",
        "run.checkpoint_every=30",
        "env.num_envs=8",
        "ppo.rollout_steps=16",
        "ppo.lr=1e-3",
        "env.schedule=[1000, 1000]",
        "env.trigger_levels=[0.1]",
        "env.episode_length=16",
        EASY_ENV,
    )
    train(cfg)
    rewards = [float(r["reward"]) for r in read_log(Path(tmp_path) / cfg.run.name)]
    first, last = sum(rewards[:4]) / 4, sum(rewards[-4:]) / 4
    assert last > first + 0.08, rewards


def test_evaluate_cli_writes_table_and_can_squeeze(tmp_path):
    run_dir = Path(train(smoke_config(tmp_path))["run_dir"])
    out = tmp_path / "eval"
    assert evaluate_main(["--checkpoint", str(run_dir), "--episodes", "3", "--device", "cpu", "--out", str(out)]) == 0
    table = json.loads((out / "table2_epoch000002.json").read_text())
    assert table["episodes"] == 3 and 0.0 <= table["esr"] <= 1.0 and table["label"] == "C1"
    # Table 2 is the whole task (the curriculum's last stage), not the phase the run stopped in (P2)
    assert table["stage"] == "P3" and "P3" in (out / "table2_epoch000002.md").read_text()
    assert (out / "table2_epoch000002.md").read_text().startswith("| metric |")
    argv = ["--checkpoint", str(run_dir), "--episodes", "1", "--device", "cpu", "--out", str(out / "trained")]
    assert evaluate_main([*argv, "--phase", "trained"]) == 0
    assert json.loads((out / "trained" / "table2_epoch000002.json").read_text())["stage"] == "P2"
    assert (
        evaluate_main(
            [
                "--checkpoint",
                str(run_dir),
                "--can-squeeze",
                "--levels",
                "3",
                "--episodes",
                "1",
                "--settle-steps",
                "30",
                "--set",
                "env.f_max=8.0",
                "--device",
                "cpu",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    squeeze = json.loads((out / "can_squeeze_epoch000002.json").read_text())
    assert squeeze["env_overrides"]["object_shape"] == "can" and squeeze["points"] <= 3
    assert squeeze["env_overrides"]["wrist_motion"] is False  # a user holding the can: no P3 shaking
    assert squeeze["episodes"] == 3 and len(squeeze["dropped_per_level"]) == 3
    assert squeeze["f_max_kgf"] == 8.0  # the env's force scale, also the plot's ideal line
    assert squeeze["points"] <= squeeze["episodes"] and sum(squeeze["dropped_per_level"]) <= 3
    assert (out / "can_squeeze_epoch000002.png").is_file()
    # each level in two envs side by side (env i holds level i % 3): exactly 3 episodes per level, split
    # 2 + 1 between its envs as Table 2 splits its episodes; a count that is not a multiple is refused
    squeeze_argv = ["--checkpoint", str(run_dir), "--can-squeeze", "--levels", "3", "--device", "cpu"]
    wide = out / "wide"
    assert evaluate_main([*squeeze_argv, "--episodes", "3", "--num-envs", "6", "--out", str(wide)]) == 0
    squeeze = json.loads((wide / "can_squeeze_epoch000002.json").read_text())
    assert squeeze["num_envs"] == 6 and squeeze["episodes"] == 9 and squeeze["episodes_per_level"] == [3, 3, 3]
    assert len(squeeze["dropped_per_level"]) == 3
    assert squeeze["points"] <= 9 and sum(squeeze["dropped_per_level"]) <= 9
    assert evaluate_main([*squeeze_argv, "--episodes", "3", "--num-envs", "4", "--out", str(wide)]) == 2


def test_a_mesh_file_object_trains_resumes_and_evaluates(tmp_path, capsys):
    """A mesh given as a file is a training object: the run keeps the file (not the mesh), a resume
    and the trained run's env load it again, and ``evaluate --object FILE`` swaps in another mesh."""
    import trimesh

    from forcegrip_rl.recipes.trained import env_config

    capsule, box = tmp_path / "capsule.stl", tmp_path / "box.obj"
    trimesh.creation.capsule(height=0.05, radius=0.02).export(capsule)
    trimesh.creation.box(extents=(0.05, 0.03, 0.04)).export(box)
    mesh_env = ['env.sim.object.types=["mesh"]', f"env.sim.object.mesh_file='{capsule}'"]
    cfg = smoke_config(tmp_path, *mesh_env)
    first = train(cfg, stop_at=1)
    saved = load_checkpoint(first["checkpoint"])["config"]["env"]["sim"]["object"]
    assert saved["mesh_file"] == str(capsule) and saved["types"] == ["mesh"] and "mesh" not in saved
    resumed = train(cfg, resume=first["run_dir"])
    assert resumed["epoch"] == 2
    ckpt = load_checkpoint(resumed["checkpoint"])
    run_object = env_config(load_config(Path(resumed["run_dir"]) / "config.toml").env, {}).sim.object
    assert run_object.mesh.volume == pytest.approx(trimesh.creation.capsule(height=0.05, radius=0.02).volume)
    out = tmp_path / "eval"
    args = ["--checkpoint", str(resumed["run_dir"]), "--episodes", "2", "--device", "cpu", "--out", str(out)]
    assert evaluate_main([*args, "--object", str(box)]) == 0
    table = json.loads((out / f"table2_epoch{ckpt['epoch']:06d}.json").read_text())
    assert table["env_overrides"]["sim"]["object"]["mesh_file"] == str(box) and table["episodes"] == 2
    assert evaluate_main([*args, "--object", "sphere", "--can-squeeze"]) == 2
    assert "the can squeeze always uses the can" in capsys.readouterr().err
    assert evaluate_main([*args, "--object", str(tmp_path / "none.stl")]) == 2
    assert "no such mesh file" in capsys.readouterr().err


def test_an_in_memory_mesh_is_not_saved_with_a_run(tmp_path):
    import trimesh

    from forcegrip_rl.recipes.config import config_to_dict
    from forcegrip_rl.sim import ObjectConfig

    cfg = smoke_config(tmp_path)
    cfg.env.sim.object = ObjectConfig(types=("mesh",), mesh=trimesh.creation.icosphere(radius=0.03))
    with pytest.raises(ConfigError, match="mesh_file"):
        config_to_dict(cfg)
    with pytest.raises(ConfigError, match="mesh_file"):
        train(cfg)
    assert not (tmp_path / "smoke").exists()  # refused before the run directory was made


def test_a_config_toml_already_in_the_directory_is_kept_not_overwritten(tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "mine"
    run_dir.mkdir()
    (run_dir / "config.toml").write_text("# my notes\n")
    sets = (f"run.root={tmp_path}", "run.name=mine", "run.progress=false", "run.epochs=2")
    assert main([str(SMOKE), *(f"--set={o}" for o in sets), "--stop-at", "1"]) == 0
    kept = list(run_dir.glob("config.toml.*.old"))
    assert [p.read_text() for p in kept] == ["# my notes\n"]
    assert kept[0].name in capsys.readouterr().err
    first = (run_dir / "config.toml").read_text()
    # the same settings through another spelling of the path: config.toml stays as it was
    monkeypatch.chdir(run_dir)
    assert main(["--resume", "."]) == 0
    assert len(list(run_dir.glob("config.toml.*.old"))) == 1
    assert (run_dir / "config.toml").read_text() == first
    # changed settings: the config they replace is kept
    monkeypatch.chdir(tmp_path)
    assert main(["--resume", "mine", "--set", "run.epochs=3"]) == 0
    kept = sorted(p.read_text() for p in run_dir.glob("config.toml.*.old"))
    assert len(kept) == 2 and first in kept
    assert load_config(run_dir / "config.toml").run.epochs == 3


def test_staggered_episodes_end_spread_out_and_training_staggers_after_its_resets(tmp_path):
    """``stagger_episodes`` starts each env's episode clock at a seeded random decision, so each env's
    first episode ends by the time limit after (length - offset) decisions; ``train`` does it after its
    resets (``run.stagger_episodes``), so that episodes end in the first epoch that a run without it
    would end none in (the object's kinematic hold outlasts the episode: no terminations)."""
    from forcegrip_rl.envs import EnvConfig, make_env
    from forcegrip_rl.recipes.ppo import stagger_episodes

    length, n = 6, 8
    env = make_env(EnvConfig(curriculum="C1", episode_length=length), num_envs=n, seed=0)
    td = env.reset()
    stagger_episodes(td, length, seed=3)
    offsets = td["step_count"].reshape(-1).clone()
    again = env.reset()
    stagger_episodes(again, length, seed=3)
    assert torch.equal(again["step_count"].reshape(-1), offsets)  # seeded: an exact resume redraws the same
    assert len(set(offsets.tolist())) > 1 and int(offsets.max()) < length
    first_end = torch.full((n,), -1)
    for t in range(1, length + 1):
        td["action"] = torch.zeros(n, 23)
        out, td = env.step_and_maybe_reset(td)
        done = out["next", "done"].reshape(-1)
        assert not bool(out["next", "terminated"].any())
        first_end[(first_end < 0) & done] = t
    assert torch.equal(first_end, length - offsets)

    log = read_log(train(smoke_config(tmp_path, "env.episode_length=12", "run.epochs=1"))["run_dir"])
    assert int(log[0]["episodes"]) >= 1  # 8 decisions of 12-decision episodes: only staggered ones end
