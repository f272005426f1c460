"""The throughput benchmark's replay loop (issue 3's ratio) must do exactly the env's physics."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import throughput  # benchmarks/ is not a package


def test_replay_reproduces_the_env_physics():
    recording = {}
    env = throughput.bench_env(3, 12, "cpu", warmup=2, recording=recording)
    calls = recording["calls"]
    assert sum(kind == "step" for kind, *_ in calls) == 12
    assert calls[0][0] == "reset" and calls[0][1] is None  # the loop's full reset comes first
    assert sum(kind == "reset" for kind, *_ in calls) == 13  # plus the env's reset path every decision
    replay = throughput.bench_replay(3, 12, "cpu", warmup=2, recording=recording)
    assert replay["final_dof_pos_max_diff_rad"] == 0.0
    assert env["worlds"] == replay["worlds"] == 3
    # the same physics, so the same solver iterations (the timed decisions' alone)
    assert env["solver_iters_step_max"] == replay["solver_iters_step_max"] >= 1
    assert env["solver_iters_mean"] == replay["solver_iters_mean"]


def test_training_loop_benchmark_accounts_for_its_epoch(tmp_path, capsys):
    import json

    import train_throughput

    out = tmp_path / "train.jsonl"
    assert (
        train_throughput.main(
            [
                "--worlds",
                "2",
                "--epochs",
                "1",
                "--rollout",
                "3",
                "--update-epochs",
                "1",
                "--minibatches",
                "1",
                "--device",
                "cpu",
                "--model",
                "gvs_channels=(4, 8)",
                "--profile",
                "500",
                "--recipe",
                str(Path(__file__).resolve().parents[1] / "recipes" / "c1_stiff.toml"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    row = json.loads(out.read_text().splitlines()[0])
    assert row["recipe"].endswith("c1_stiff.toml")
    assert 1 <= row["solver_iters_mean"] <= row["solver_iters_step_max"] <= 20  # the timed epoch's, not NaN
    from forcegrip_rl.models import make_agent
    from forcegrip_rl.recipes.config import ModelConfig

    small = make_agent(ModelConfig(gvs_channels=(4, 8)))  # the network --model asked for was the one timed
    assert (
        row["parameters"]
        == sum(p.numel() for p in small.parameters())
        < sum(p.numel() for p in make_agent().parameters())
    )
    ops = row["profile_update"]  # the update's operators, heaviest first (all of them: K is large)
    times = [op["self_ms"] for op in ops]
    assert 10 < len(ops) <= 500 and times == sorted(times, reverse=True) and ops[0]["clock"] == "cpu"
    assert any("convolution_backward" in op["op"] and op["calls"] > 0 for op in ops)  # the global-voxel conv's
    split = row["split_s"]
    assert set(split) == {"collect", "normalizer", "gae", "update"} and all(v > 0 for v in split.values())
    assert abs(row["epoch_s"] - sum(split.values())) < 1e-9
    assert row["agent_steps_per_s"] == 2 * 3 / row["epoch_s"]
    assert row["env_only_s"] > 0 and row["inference_only_s"] > 0


def test_update_alone_runs_on_a_synthetic_rollout_shaped_like_collects(tmp_path):
    """train_throughput --synthetic: the update on a physics-free batch with the keys, shapes and
    dtypes of a real collect() batch (those the loss and GAE read), so its timing is the update's."""
    import json

    import train_throughput

    from forcegrip_rl.envs import EnvConfig, make_env
    from forcegrip_rl.models import make_agent
    from forcegrip_rl.recipes.ppo import collect

    agent = make_agent()
    env = make_env(EnvConfig(curriculum="C1"), 2, "cpu", 0)
    real, _ = collect(env, agent, env.reset(), 3)
    env.close()
    fake = train_throughput.synthetic_rollout(agent, 2, 3, torch.device("cpu"))
    bookkeeping = {("next", "stats"), ("next", "episode_reward"), ("next", "step_count")}
    keys = [k for k in real.keys(True, True) if not any(k[: len(b)] == b for b in bookkeeping if isinstance(k, tuple))]
    for k in keys:
        assert k in fake.keys(True, True), k
        assert (fake[k].shape, fake[k].dtype) == (real[k].shape, real[k].dtype), k
    out = tmp_path / "u.jsonl"
    argv = ["--synthetic", "--worlds", "3", "--rollout", "4", "--epochs", "1", "--update-epochs", "1"]
    assert train_throughput.main([*argv, "--minibatches", "2", "--device", "cpu", "--out", str(out)]) == 0
    row = json.loads(out.read_text())
    assert row["mode"] == "update_alone" and set(row["split_s"]) == {"normalizer", "gae", "update"}
    assert all(v > 0 for v in row["split_s"].values())


def test_policy_hold_protocols_on_the_shipped_policy():
    """benchmarks/policy_hold.py in the full env: the shipped policy keeps a sphere at u = 0.5 and
    grips near the 5 kgf asked; the staircase reports one error per level and the holding fraction."""
    import argparse

    import policy_hold

    from forcegrip_rl.recipes.sources import load_source

    policy = load_source(Path(__file__).resolve().parents[1] / "policies" / "c1.pt", torch.device("cpu"))
    args = argparse.Namespace(worlds=2, wrist_motion=False, device="cpu", seed=11, seconds=1.5, levels=[0.5])
    (row,) = policy_hold.levels(policy, args, "sphere")
    assert row["holding"] == 1.0 and 2.5 < row["median_grip_kgf"] < 7.5, row
    stair = policy_hold.staircase(policy, args, "sphere", steps_per_level=2)  # u = 0, then 0 and 1
    assert len(stair["median_abs_error_per_level"]) == 2 and 0.0 <= stair["holding"] <= 1.0


PROBE = """
import json, sys
import warp as wp

@wp.kernel
def double(a: wp.array(dtype=float)):
    a[wp.tid()] = a[wp.tid()] * 2.0

a = wp.ones(3, dtype=float, device="cpu")
wp.launch(double, dim=3, inputs=[a], device="cpu")
module = wp.get_module(double.__module__)
states = [module.get_module_identifier()]

@wp.kernel
def halve(a: wp.array(dtype=float)):  # the module gains a kernel after its first load: a second state
    a[wp.tid()] = a[wp.tid()] * 0.5

wp.launch(halve, dim=3, inputs=[a], device="cpu")
states.append(module.get_module_identifier())
json.dump({"version": wp.__version__, "states": states}, open(sys.argv[1], "w"))
"""


def test_gpu_kernel_cache_holds_every_state_a_module_was_loaded_in(tmp_path):
    """A fresh GPU machine looks up ``<version>/<module id>/<module id>.sm90.cubin`` for each state of each
    module it loads; the harvester must write each state that the program loaded, not only the last."""
    import json
    import tarfile

    import warp_cuda_cache

    probe, states, out = tmp_path / "probe.py", tmp_path / "states.json", tmp_path / "cache.tar.xz"
    probe.write_text(PROBE)
    assert warp_cuda_cache.main(["--out", str(out), "--run", f"{probe} {states}"]) == 0
    seen = json.loads(states.read_text())
    assert len(set(seen["states"])) == 2
    with tarfile.open(out) as tar:
        names = set(tar.getnames())
        for ident in seen["states"]:
            cubin = f"{seen['version']}/{ident}/{ident}.sm90.cubin"
            assert cubin in names and f"{seen['version']}/{ident}/{ident}.meta" in names
            assert tar.extractfile(cubin).read(4) == b"\x7fELF"


@pytest.mark.parametrize("policy", [None, "policies/c1.pt"])
def test_solver_sweep_counts_every_world_decisions_iterations_on_a_recipes_physics(tmp_path, policy):
    """The sweep's iteration tail (what a GPU pays: each step runs its slowest world's iterations)
    counts each world at each timed decision once, ``--recipe`` replaces the physics, and ``--policy``
    records the load with a checkpoint in its own env (the shipped policy's curriculum, C1, not the
    scripted grasp's C6)."""
    import json

    import solver_sweep

    assert solver_sweep.hist_quantile([0, 5, 3, 1, 1], 0.5) == 1
    assert solver_sweep.hist_quantile([0, 5, 3, 1, 1], 0.8) == 2
    assert solver_sweep.hist_quantile([0, 5, 3, 1, 1], 0.99) == 4
    out = tmp_path / "sweep.jsonl"
    argv = ["--device", "cpu", "--worlds", "3", "--decisions", "4", "--burn-in", "2", "--warmup", "1"]
    recipe = str(Path(__file__).resolve().parents[1] / "recipes" / "c1_stiff.toml")
    argv += ["--only", "baseline", "--breakdown", "none", "--recipe", recipe, "--out", str(out)]
    if policy is not None:
        argv += ["--policy", str(Path(__file__).resolve().parents[1] / policy)]
    assert solver_sweep.main(argv) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    (record,) = [r for r in rows if r["mode"] == "record"]
    assert record["curriculum"] == ("C6" if policy is None else "C1")
    settings = {r["name"]: r for r in rows if r["mode"] == "setting"}
    assert set(settings) == {"ref", "baseline"}
    for r in settings.values():
        hist = r["niter_hist"]
        assert len(hist) == r["options"]["iterations"] + 1
        assert sum(hist) == 3 * 4  # worlds x timed decisions
        assert max(k for k, c in enumerate(hist) if c) == r["niter_max"]
        assert r["niter_mean"] <= r["niter_decision_max_mean"] <= r["niter_max"]
        assert abs(r["niter_mean"] - sum(k * c for k, c in enumerate(hist)) / sum(hist)) < 1e-5
        assert abs(r["options"]["impratio"] - 10.0) < 1e-4  # recipes/c1_stiff.toml's friction, not the default's 1
        assert r["recipe"] == recipe
