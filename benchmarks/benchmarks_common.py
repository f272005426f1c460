"""Helpers shared by the benchmark scripts."""

from __future__ import annotations

import torch


def flexion_action(n: int, device) -> torch.Tensor:
    from forcegrip_rl.assets import load_hand_json

    flex = [bool(d["is_flexion"]) for j in load_hand_json()["joints"] for d in j["dofs"]]
    a = torch.zeros(n, 23, device=device)
    a[:, torch.tensor(flex)] = -0.5
    return a


def sync(device):
    """Wait for ``device``'s queued work (that device's, with ``cuda:1``; nothing on the CPU)."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def emit(row: dict, out: str | None) -> None:
    """Print ``row`` as one JSON line and append it to the file ``out`` (if given)."""
    import json

    line = json.dumps(row)
    print(line, flush=True)
    if out:
        with open(out, "a") as f:
            f.write(line + "\n")
