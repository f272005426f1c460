"""The policy shipped in ``policies/`` (the C1 chain's latest checkpoint): it loads on a CPU install
through the same entry points as a training checkpoint, and it grips - a broken file, network or
normalizer would not follow the trigger."""

import json
from pathlib import Path

from forcegrip_rl.recipes.evaluate import main as evaluate_main
from forcegrip_rl.recipes.play import play
from forcegrip_rl.runs import load_checkpoint

POLICY = Path(__file__).resolve().parents[1] / "policies" / "c1.pt"


def test_shipped_policy_runs_an_evaluation_episode_on_cpu(tmp_path):
    summary = json.loads(POLICY.with_suffix(".json").read_text())
    assert load_checkpoint(POLICY)["epoch"] == summary["epoch"]
    out = tmp_path / "eval"
    args = ["--checkpoint", str(POLICY), "--episodes", "1", "--num-envs", "1", "--device", "cpu", "--out", str(out)]
    assert evaluate_main(args) == 0
    table = json.loads(next(out.glob("table2_epoch*.json")).read_text())
    assert table["episodes"] == 1 and table["epoch"] == summary["epoch"]


def test_shipped_policy_follows_a_constant_trigger(tmp_path):
    profile = tmp_path / "half.csv"
    profile.write_text("0.5\n" * 60)  # 2 s at u = 0.5: 5 kgf
    result = play(POLICY, str(profile), worlds=4, obj="sphere", device="cpu", seed=3)
    per_world = sorted(sorted(w)[15] for w in zip(*result["grip_kgf"][-30:]))  # median of each world's last second
    assert per_world[-1] > 3.0, per_world  # the best world squeezes near the 5 kgf asked
    assert per_world[0] < 8.0, per_world  # and none clamps far past it
