"""Watch a policy grip in the browser, live: the hand, the object and the contact forces (arrows),
with a trigger slider, the target and measured grip (numbers and a plot), the object and the wrist
motion to choose, and Newton's pause / step / reset.

    python -m forcegrip_rl.recipes.view --policy scripted                        # the scripted grip controller
    python -m forcegrip_rl.recipes.view --policy runs/c1                         # then open the printed address
    python -m forcegrip_rl.recipes.view --policy runs/c1/export/policy_epoch000290_unity.onnx --object can
    python -m forcegrip_rl.recipes.view --policy runs/c1 --host 0.0.0.0 --port 8080   # from another machine

One world on the CPU (``--device``), in real time (the policy's decisions per second: 30 by default;
``--rate``) when the machine keeps up (the panel shows the rate reached). Moving the slider sets the
trigger u the policy sees at the next decision (target grip 10 kgf x u). Ctrl-C stops. Needs
``pip install 'forcegrip-rl[view]'`` (viser).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from forcegrip_rl.deploy import FRAMES
from forcegrip_rl.recipes.cli import add_verbose, float_at_least, int_at_least
from forcegrip_rl.recipes.config import ConfigError, resolve_device
from forcegrip_rl.recipes.sources import OBJECTS, load_source
from forcegrip_rl.runs import RunError, quiet_warp

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m forcegrip_rl.recipes.view", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--policy", required=True, help="checkpoint file, run directory, exported .onnx, or 'scripted' (no training)"
    )
    parser.add_argument("--object", dest="obj", default="random", choices=OBJECTS, help="object at start")
    parser.add_argument("--wrist-motion", action="store_true", help="start with random wrist motion (P3)")
    parser.add_argument(
        "--trigger",
        type=float_at_least(0.0, maximum=1.0),
        default=0.0,
        help="trigger u in [0, 1] at start (default: %(default)s)",
    )
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to serve on (0.0.0.0: every interface) (default: %(default)s)"
    )
    parser.add_argument(
        "--port",
        type=int_at_least(0, maximum=65535),
        default=8080,
        help="port to serve on (0: any free port) (default: %(default)s)",
    )
    parser.add_argument(
        "--rate",
        type=float_at_least(0.0),
        help="decisions per second of wall time (default: real time, the policy's decision rate; 0: flat out)",
    )
    parser.add_argument("--paused", action="store_true", help="start paused")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (one world) (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frame", choices=FRAMES, help="observation frame of an .onnx without its .onnx.json")
    add_verbose(parser)
    args = parser.parse_args(argv)
    quiet_warp(args.verbose)
    try:
        from forcegrip_rl.viz.live import LiveViewer, ViewConfig

        cfg = ViewConfig(
            host=args.host,
            port=args.port,
            obj=args.obj,
            wrist_motion=args.wrist_motion,
            trigger=args.trigger,
            rate=args.rate,
            paused=args.paused,
            seed=args.seed,
        )
        device = resolve_device(args.device)
        viewer = LiveViewer(load_source(args.policy, device, args.frame), cfg, device)
    except (ConfigError, RunError, ImportError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"ForceGrip viewer: open {viewer.url} (Ctrl-C stops)", flush=True)
    try:
        viewer.run()
    except KeyboardInterrupt:
        pass
    finally:
        print(f"{viewer.decisions} decisions at {viewer.decision_rate:.1f} decisions/s", flush=True)
        viewer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
