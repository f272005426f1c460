"""Build a GPU machine's Warp kernel cache on a machine without a GPU, so a fresh one skips its cold compile.

A fresh GPU machine spends about 140 s compiling the Warp and MuJoCo Warp kernels before a benchmark or a
training slice starts. This script runs the same programs here on the CPU, small (few worlds, two epochs),
and each time one of them loads a Warp module it compiles that module, in the state it is in then (a
module gains kernels and overloads as a program runs, and the GPU loads each state), ahead of time for the
GPU's architecture (``wp.compile_aot_module``, NVRTC, no GPU needed). The result is packed as a tar.xz
laid out like ``$WARP_CACHE_PATH``, for ``gpu_train_slice.sh``'s ``CACHE_IN=FILE`` or a plain ``tar -xJf``
there. A module whose hash differs on the GPU (kernels only created on CUDA, or launched there with
another block size) is compiled there as usual, so a partial match costs nothing but its files; the
number of cubins in ``$WARP_CACHE_PATH`` before and after a program shows how much was matched.

Warp picks CUBIN over PTX when the driver's CUDA version is older than Warp's toolkit (13.0 drivers on
the GPU machines, 13.4 in warp-lang 1.19), so CUBIN is written; ``--ptx`` writes PTX as well.

    PYTHONPATH=src python benchmarks/warp_cuda_cache.py --out .device/warp_cache.tar.xz
"""

from __future__ import annotations

import argparse
import os
import runpy
import shlex
import sys
import tarfile
import tempfile
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent

DEFAULT_RUNS = (
    "benchmarks/throughput.py --mode all --worlds 4 --decisions 12 --warmup 2 --device cpu",
    (
        "-m forcegrip_rl.recipes.ppo recipes/c1_stiff.toml --device cpu --set env.num_envs=4"
        " --set ppo.rollout_steps=8 --set run.epochs=2 --set run.root='{tmp}' --set run.name='harvest'"
        " --set run.checkpoint_every=1 --set run.progress=false --wandb disabled"
    ),
    "-m forcegrip_rl.recipes.evaluate --checkpoint {tmp}/harvest --device cpu --episodes 4 --no-progress --out {tmp}/e",
    (
        "-m forcegrip_rl.recipes.evaluate --checkpoint {tmp}/harvest --device cpu --can-squeeze --levels 3"
        " --episodes 2 --no-progress --out {tmp}/e"
    ),
)
"""The programs a GPU call runs (benchmarks, a training slice, its evaluation), at CPU size. ``{tmp}`` is a
scratch folder."""


def run_program(command: str) -> None:
    """Run ``command`` (``-m module args`` or ``script.py args``) in this process, as ``python`` would."""
    argv = shlex.split(command)
    if argv[0] == "-m":
        sys.argv = [argv[1], *argv[2:]]
        target, run = argv[1], runpy.run_module
        kwargs = {"run_name": "__main__", "alter_sys": True}
    else:
        sys.argv = argv
        target, run = argv[0], runpy.run_path
        kwargs = {"run_name": "__main__"}
        sys.path.insert(0, str(Path(argv[0]).resolve().parent))
    try:
        run(target, **kwargs)
    except SystemExit as e:
        if e.code not in (0, None):
            raise SystemExit(f"warp_cuda_cache: {command!r} exited with {e.code}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="the packed cache (.tar.xz) to write")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability to compile for (H100/H200: 90)")
    p.add_argument("--ptx", action="store_true", help="write PTX as well as CUBIN")
    p.add_argument(
        "--run",
        action="append",
        help="a program to harvest kernels from (repeatable; default: the GPU calls' benchmarks, slice, evaluation)",
    )
    args = p.parse_args(argv)
    out = Path(args.out)
    if not out.parent.is_dir():
        p.error(f"--out: folder {out.parent} does not exist")

    import warp as wp
    from warp._src.context import Module

    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        compiled: set[str] = set()
        timer = {"compile_s": 0.0}
        cpu_load = Module.load

        def load_and_compile_for_gpu(module, device, *a, **kw):
            """Module.load, then the same module, as it is at this point of the program, compiled for the
            GPU: a module gains kernels (and overloads) as a program runs, and the GPU loads each state."""
            result = cpu_load(module, device, *a, **kw)
            ident = module.get_module_identifier()
            if ident not in compiled:
                compiled.add(ident)
                t0 = time.perf_counter()
                module_dir = cache / wp.__version__ / ident
                try:
                    for use_ptx in (False, True) if args.ptx else (False,):
                        wp.compile_aot_module(module, arch=args.arch, module_dir=module_dir, use_ptx=use_ptx)
                except RuntimeError as e:  # e.g. a module of generic kernels with no overload yet
                    print(f"warp_cuda_cache: {module.name} not compiled: {e}", file=sys.stderr)
                timer["compile_s"] += time.perf_counter() - t0
            return result

        Module.load = load_and_compile_for_gpu
        t0 = time.perf_counter()
        try:
            for command in args.run or DEFAULT_RUNS:
                print(f"warp_cuda_cache: running {command.format(tmp=tmp)}", flush=True)
                run_program(command.format(tmp=tmp))
        finally:
            Module.load = cpu_load
        t_run = time.perf_counter() - t0 - timer["compile_s"]
        kept = [f for f in cache.rglob("*") if f.is_file() and f.suffix in (".cubin", ".ptx", ".meta")]
        with tarfile.open(out, "w:xz", preset=6) as tar:
            for f in kept:
                tar.add(f, arcname=str(f.relative_to(cache)))
    print(
        f"warp_cuda_cache: {len(compiled)} module states for sm_{args.arch} ({t_run:.0f} s running the programs, "
        f"{timer['compile_s']:.0f} s compiling): {out} {out.stat().st_size / 2**20:.1f} MiB"
    )
    return 0


if __name__ == "__main__":
    os.chdir(_HERE.parent)
    sys.exit(main())
