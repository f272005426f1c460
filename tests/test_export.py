"""Deployment: the flat-observation policy equals the training policy; ONNX export reproduces it."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
from test_ppo_recipe import smoke_config
from torchrl.envs.utils import ExplorationType, set_exploration_type

from forcegrip_rl.deploy import FlatPolicy
from forcegrip_rl.envs import EnvConfig, make_env
from forcegrip_rl.models import ModelConfig, make_agent
from forcegrip_rl.recipes.export import main as export_main
from forcegrip_rl.recipes.ppo import train

TINY = ModelConfig(
    hand_widths=[32],
    object_widths=[32],
    task_widths=[32],
    gvs_channels=[4],
    gvs_features=32,
    lvs_grid_features=4,
    lvs_features=32,
    trunk_widths=[64],
)


@pytest.mark.parametrize("frame", ["ovr", "unity"])
def test_flat_policy_equals_the_training_policy(frame):
    torch.manual_seed(0)
    agent = make_agent(TINY)
    torch.nn.init.normal_(agent.actor.module[0].module.head.weight, std=0.3)  # actions far from 0
    env = make_env(EnvConfig(flat_observation=True, flat_frame=frame), num_envs=3)
    rollout = env.rollout(3, break_when_any_done=False)
    agent.normalizer.update(rollout)  # non-trivial statistics
    td = rollout[:, -1]["next"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = agent.policy(td.clone())["action"]
    assert expected.abs().max() > 0.2
    got = FlatPolicy(agent, frame)(td["observation_flat"])
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
    if frame == "unity":  # the frame matters: the OVR policy on the Unity observation differs
        assert (FlatPolicy(agent, "ovr")(td["observation_flat"]) - expected).abs().max() > 1e-3


def test_export_cli_writes_onnx_that_reproduces_the_policy(tmp_path, capsys):
    run_dir = train(smoke_config(tmp_path))["run_dir"]
    out = tmp_path / "policy.onnx"
    assert export_main(["--checkpoint", str(run_dir), "--out", str(out)]) == 0
    assert "max |action difference|" in capsys.readouterr().out
    layout = json.loads(out.with_suffix(".onnx.json").read_text())
    assert layout["input"]["shape"] == ["batch", 3023] and layout["input"]["frame"] == "unity"
    assert len(layout["output"]["dofs"]) == 23 and layout["epoch"] == 2 and layout["onnx_opset"] == 15
    assert sum(b["size"] for b in layout["observation_blocks"]) == 3023
    from forcegrip_rl.recipes.evaluate import load_agent
    from forcegrip_rl.recipes.ppo import load_checkpoint

    policy = FlatPolicy(load_agent(load_checkpoint(run_dir), torch.device("cpu"))[1], "unity")
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    for batch in (1, 7):  # dynamic batch
        obs = torch.rand(batch, 3023)
        got = session.run(["action"], {"observation_flat": obs.numpy()})[0]
        np.testing.assert_allclose(got, policy(obs).numpy(), atol=1e-5)


def test_export_cli_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert export_main(["--checkpoint", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_flat_policy_rejects_wrong_shapes_and_frames():
    agent = make_agent(TINY)
    with pytest.raises(ValueError, match="frame"):
        FlatPolicy(agent, "left")
    with pytest.raises(ValueError, match="3023"):
        FlatPolicy(agent)(torch.zeros(2, 3000))
