"""Run by tests/test_distributed.py under torchrun: a tiny distributed PPO training on CPU (gloo).

    python -m torch.distributed.run --standalone --nproc_per_node=2 tests/dist_worker.py OUT [EPOCHS [--resume]]
Each rank writes OUT/rank<R>.pt with its flattened parameters and train()'s result.
"""

import os
import sys

import torch

from forcegrip_rl.recipes.config import load_config
from forcegrip_rl.recipes.ppo import train
from forcegrip_rl.runs import quiet_warp

quiet_warp()
torch.set_num_threads(1)

out = sys.argv[1]
epochs = int(sys.argv[2]) if len(sys.argv) > 2 else 2
resume = "--resume" in sys.argv
here = os.path.dirname(os.path.abspath(__file__))
cfg = load_config(
    os.path.join(here, "..", "recipes", "smoke.toml"),
    [
        f"run.root={out!r}",
        "run.name='dist'",
        "run.epochs=2",
        "run.progress=false",
        "env.num_envs=2",
        "ppo.rollout_steps=4",
    ],
)
result = train(cfg, resume=os.path.join(out, "dist") if resume else None, stop_at=epochs)
rank = int(os.environ["RANK"])
params = None
ckpt = torch.load(result["checkpoint"], map_location="cpu", weights_only=False) if rank == 0 else None
torch.save({"result": result, "ckpt_model": ckpt["model"] if ckpt else None}, os.path.join(out, f"rank{rank}.pt"))
