"""torchrun data-parallel PPO on CPU (gloo, 2 processes, tiny env): ranks stay identical, the global
batch is the sum of the ranks' batches, and a distributed run resumes exactly."""

import os
import subprocess
import sys

import pytest
import torch

WORKER = os.path.join(os.path.dirname(__file__), "dist_worker.py")


def torchrun(out, *args):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", WORKER, str(out), *args]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return [torch.load(out / f"rank{r}.pt", weights_only=False) for r in (0, 1)]


@pytest.fixture(scope="module")
def two_epochs(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist_full")
    return out, torchrun(out, "2")


def test_ranks_stay_identical_and_batch_is_global(two_epochs):
    out, (r0, r1) = two_epochs
    # both ranks report the same parameter checksum (train() also checks it across ranks)
    assert r0["result"]["param_checksum"] == r1["result"]["param_checksum"]
    assert r0["result"]["agent_steps"] == 2 * (2 * 4) * 2  # ranks x (envs x decisions) x epochs
    ckpt = torch.load(out / "dist" / "checkpoints" / "epoch_000002.pt", weights_only=False)
    assert isinstance(ckpt["rng"], list) and len(ckpt["rng"]) == 2 and ckpt["world_size"] == 2


def test_distributed_resume_equals_uninterrupted(two_epochs, tmp_path):
    _, (full, _) = two_epochs
    torchrun(tmp_path, "1")
    r0, r1 = torchrun(tmp_path, "2", "--resume")
    assert r0["result"]["param_checksum"] == r1["result"]["param_checksum"] == full["result"]["param_checksum"]
    for k, v in full["ckpt_model"].items():
        torch.testing.assert_close(r0["ckpt_model"][k], v, rtol=0, atol=0, msg=k)
