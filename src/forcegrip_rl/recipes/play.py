"""Play a trained policy (a checkpoint, or an exported ONNX file; or the scripted grip controller)
against a trigger profile and plot how its grip force follows it: target 10 kgf x u(t) and measured
total grip [kgf] over time.

    python -m forcegrip_rl.recipes.play --policy runs/c1 --profile ramp --seconds 10
    python -m forcegrip_rl.recipes.play --policy runs/c1/export/policy_epoch000290_unity.onnx --profile sine
    python -m forcegrip_rl.recipes.play --policy runs/c1 --profile my_trigger.csv --object can
    python -m forcegrip_rl.recipes.play --policy runs/c1 --worlds 1 --video mp4        # + 4 PNG key frames
    python -m forcegrip_rl.recipes.play --policy scripted --video gif                   # no training needed

Profiles: ``ramp`` (0 -> 1 -> 0), ``steps`` (0, 0.25, 0.5, 0.75, 1, 0.5, 0 held in turn), ``sine``
(0.5 + 0.4 sin(2 pi 0.25 Hz t)), or a text/CSV file with one trigger value in [0, 1] per decision
(the first column, or the one named "trigger" under a header row; a "world" column: the first world's
rows, so that a ``play`` CSV plays again). Times are in the policy's own decisions (30 Hz unless its
physics says otherwise). One world per ``--worlds``, each with its own random object of ``--object``
(``random``: sphere, box or cylinder; or one of them; ``can``), wrists still unless ``--wrist-motion``.
An episode lasts the whole profile; a world whose object leaves the hand starts a new one (marked in
the plot). Writes ``play_<profile>.png``, ``.csv`` (per decision and world) and ``.json`` (mean
|grip - target| and Pearson r after ``--settle`` seconds) to ``--out``. ``--video gif|mp4`` renders
world 0 headless (Newton's ray-traced camera, CPU or CUDA) to ``play_<profile>.gif|mp4`` with the
contact forces as arrows and the trigger/grip trace below, and ``--keyframes N`` PNG frames
``play_<profile>_frameNNNN.png`` (see :mod:`forcegrip_rl.viz.replay`). A progress bar follows the
decisions; Ctrl-C ends the profile early and writes the decisions played so far.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torchrl.envs.utils import step_mdp
from tqdm import tqdm

from forcegrip_rl.deploy import FRAMES
from forcegrip_rl.envs import DECISION_HZ
from forcegrip_rl.eval.metrics import pearson_r
from forcegrip_rl.eval.plots import tracking_figure
from forcegrip_rl.recipes.cli import add_verbose, float_at_least, int_at_least
from forcegrip_rl.recipes.config import ConfigError, resolve_device
from forcegrip_rl.recipes.sources import OBJECTS, SCRIPTED, PolicySource, load_source, object_overrides
from forcegrip_rl.runs import RunError, atomic_write, find_checkpoint, notice, quiet_warp, run_dir_of, write_json
from forcegrip_rl.viz.replay import VIDEO_FORMATS, ReplayConfig, ReplayRecorder

__all__ = ["PROFILES", "file_profile", "main", "play", "profile_name", "trigger_profile"]

PROFILES = ("ramp", "steps", "sine")


def trigger_profile(profile: str, decisions: int, decision_hz: float = DECISION_HZ) -> torch.Tensor:
    """(T,) trigger values in [0, 1], one per decision (``decision_hz`` of them a second): a named
    profile over ``decisions``, or a text/CSV file's values (its own length; ``decisions`` ignored),
    see :func:`file_profile`."""
    t = torch.arange(decisions, dtype=torch.float64)
    if profile == "ramp":  # 0 -> 1 at decision (T - 1) // 2 -> 0 at the last
        peak = (decisions - 1) // 2
        u = torch.where(t <= peak, t / max(peak, 1), (decisions - 1 - t) / max(decisions - 1 - peak, 1))
    elif profile == "steps":
        levels = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0, 0.5, 0.0], dtype=torch.float64)
        u = levels[(t * len(levels) / decisions).long().clamp(max=len(levels) - 1)]
    elif profile == "sine":
        u = 0.5 + 0.4 * torch.sin(2.0 * math.pi * 0.25 * t / decision_hz)
    else:
        u = file_profile(profile)
    return u.float()


def file_profile(profile: str | Path) -> torch.Tensor:
    """(T,) float64 trigger values in [0, 1] of a text/CSV file, one per decision: its first column,
    or under a header row (a first row whose first cell is not a number; names compared without
    case, quotes or a byte-order mark) the column named "trigger", which a header of several columns
    must have.
    A file with a "world" column (``play``'s own CSV) gives the rows of its first world. Blank rows
    and rows starting with "#" are skipped. A ValueError names the file and row of anything else."""
    path = Path(profile)
    if not path.is_file():
        what = "no such file" if path.suffix or path.parent != Path(".") else "not a profile name or a file"
        raise ValueError(f"profile must be one of {PROFILES} or a file of trigger values: {str(profile)!r} is {what}")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not a text file of trigger values") from None
    values: list[float] = []
    column, world_column, world, first = 0, None, None, True
    for i, row in enumerate(csv.reader(io.StringIO(text)), 1):
        cells = [c.strip() for c in row]
        if not cells or not cells[0] or cells[0].startswith("#"):
            continue
        if first:
            first = False
            try:
                float(cells[0])
            except ValueError:  # the first row holds column names
                header = [c.lower() for c in cells]
                if "trigger" in header:
                    column = header.index("trigger")
                elif len(header) > 1:
                    raise ValueError(f"{path}:{i}: the header {cells} has no 'trigger' column") from None
                world_column = header.index("world") if "world" in header else None
                continue
        try:
            if world_column is not None:
                world = cells[world_column] if world is None else world
                if cells[world_column] != world:
                    continue
            values.append(float(cells[column]))
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{i}: not a number: {','.join(row)!r}") from None
    u = torch.tensor(values, dtype=torch.float64)
    if len(u) == 0:
        raise ValueError(f"{path} holds no trigger values")
    bad = ~torch.isfinite(u) | (u < 0.0) | (u > 1.0)
    if bad.any():
        i = int(bad.nonzero()[0])
        raise ValueError(f"{path}: trigger values must be in [0, 1]; value {i + 1} is {float(u[i])}")
    return u


def profile_name(profile: str) -> str:
    """The name of a profile in output file names: a named profile itself, a file's stem (with
    ``_file`` added where the stem is a named profile's, so that ``ramp.csv`` keeps ``ramp``'s files)."""
    path = Path(profile)
    if profile in PROFILES or not path.is_file():
        return profile
    return f"{path.stem}_file" if path.stem in PROFILES else path.stem


@torch.no_grad()
def play(
    policy: PolicySource | str | Path,
    profile: str = "ramp",
    *,
    seconds: float = 10.0,
    worlds: int = 4,
    obj: str = "random",
    wrist_motion: bool = False,
    settle: float = 1.0,
    device: str = "auto",
    seed: int = 7,
    frame: str | None = None,
    progress: bool = False,
    video: Path | None = None,
    keyframes: int = 0,
    keyframe_stem: Path | None = None,
    replay: ReplayConfig | None = None,
) -> dict[str, Any]:
    """Run ``policy`` (a source, or a checkpoint file, run directory, ``.onnx`` or ``"scripted"``;
    ``frame`` for an ``.onnx`` without its layout file) against the trigger profile; returns
    per-decision traces (trigger, grip [kgf], episode starts), the tracking summary and the rendered
    files (``progress``: a progress bar). World 0 is rendered to ``video`` (``.mp4`` or ``.gif``) and
    ``keyframes`` PNGs ``<keyframe_stem>_frameNNNN.png`` (see
    :class:`~forcegrip_rl.viz.replay.ReplayRecorder`). Ctrl-C ends the profile early: the result
    (and the video) covers the decisions played."""
    dev = resolve_device(device)
    torch.manual_seed(seed)
    source = policy if isinstance(policy, PolicySource) else load_source(policy, dev, frame)
    hz = source.decision_hz
    u = trigger_profile(profile, max(1, round(seconds * hz)), hz)
    steps = len(u)
    if steps <= round(settle * hz):
        notice(
            f"the profile lasts {steps / hz:.2f} s ({steps} decisions at {hz:g} Hz), no longer than "
            f"--settle {settle:g} s: the summary (error, r) will be empty; lower --settle to get one"
        )
    overrides = {
        "episode_length": steps + 1,
        "trigger_track": u.tolist(),  # the profile, one value per decision, for every world
        "wrist_motion": wrist_motion,
        **object_overrides(obj),
    }
    env = source.make_env(overrides, worlds, dev, seed)
    f_max = env.config.f_max  # [kgf] at u = 1
    td = env.reset()
    source.reset(torch.ones(worlds, dtype=torch.bool, device=env.device))
    recorder = None
    if video is not None or keyframes:
        recorder = ReplayRecorder(
            env.base_env.sim, steps, f_max, video=video, keyframes=keyframes, keyframe_stem=keyframe_stem, cfg=replay
        )
    rows_u, rows_grip, rows_start = [], [], []
    started = torch.ones(worlds, dtype=torch.bool, device=env.device)
    bar = tqdm(total=steps, desc="decisions", unit="", disable=not progress, leave=False)
    try:
        for _ in range(steps):
            out = env.step(source(td))
            rows_u.append(out["next", "stats", "trigger"].reshape(worlds))
            rows_grip.append(out["next", "stats", "grip_kgf"].reshape(worlds))
            rows_start.append(started.clone())
            if recorder is not None:  # the state after this decision, before a lost object's world restarts
                recorder.capture(float(rows_u[-1][0]), float(rows_grip[-1][0]), new_episode=bool(started[0]))
            started = out["next", "done"].reshape(worlds).clone()
            td = env.maybe_reset(step_mdp(out, exclude_action=False))
            source.reset(started)
            bar.update()
    except KeyboardInterrupt:
        if not rows_grip:
            raise
        notice(f"interrupted: keeping the first {len(rows_grip)} of {steps} decisions")
    finally:
        bar.close()
        files = recorder.close() if recorder is not None else []
    env.close()
    steps = min(len(rows_u), len(rows_grip), len(rows_start))
    rows_u, rows_grip, rows_start = rows_u[:steps], rows_grip[:steps], rows_start[:steps]
    trig = torch.stack(rows_u).cpu()  # (T, W)
    grip = torch.stack(rows_grip).cpu()
    starts = torch.stack(rows_start).cpu()
    target = f_max * trig
    keep = torch.arange(steps) >= round(settle * hz)
    err = (grip - target)[keep].abs()
    return {
        **source.info,
        "source": source.label,
        "profile": profile,
        "object": obj,
        "wrist_motion": wrist_motion,
        "decisions": steps,
        "decision_hz": hz,
        "worlds": worlds,
        "settle_s": settle,
        "f_max_kgf": f_max,
        "mean_abs_error_kgf": float(err.mean()) if err.numel() else math.nan,
        "pearson_r": pearson_r(target[keep].flatten(), grip[keep].flatten()) if int(keep.sum()) >= 2 else math.nan,
        "episode_starts": int(starts[1:].sum()),
        "trigger": trig.tolist(),
        "grip_kgf": grip.tolist(),
        "episode_start": starts.tolist(),
        "rendered": [str(f) for f in files],
    }


def _write(result: dict[str, Any], out: Path) -> list[Path]:
    name = profile_name(result["profile"])
    png, table, js = (out / f"play_{name}.{ext}" for ext in ("png", "csv", "json"))
    out.mkdir(parents=True, exist_ok=True)
    trig, grip, starts = (torch.tensor(result[k]) for k in ("trigger", "grip_kgf", "episode_start"))
    f_max, hz = result["f_max_kgf"], result["decision_hz"]
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow(["decision", "time_s", "world", "trigger", "target_kgf", "grip_kgf", "episode_start"])
    for t in range(trig.shape[0]):
        for k in range(trig.shape[1]):
            u = float(trig[t, k])
            w.writerow(
                [
                    t,
                    f"{t / hz:.4f}",
                    k,
                    f"{u:.5f}",
                    f"{f_max * u:.4f}",
                    f"{float(grip[t, k]):.4f}",
                    int(starts[t, k]),
                ]
            )
    atomic_write(table, text.getvalue())
    write_json(js, {k: v for k, v in result.items() if k not in ("trigger", "grip_kgf", "episode_start")})
    title = f"{name}: mean |error| {result['mean_abs_error_kgf']:.2f} kgf, r = {result['pearson_r']:.3f}"
    tracking_figure(trig, grip, starts, png, dt=1.0 / hz, f_max=f_max, title=title)
    return [png, table, js]


def _out_dir(args: argparse.Namespace) -> Path:
    """``--out``, else ``<run dir>/play`` of the policy (``runs/scripted/play`` for the scripted
    controller); created before any work is done."""
    if args.out:
        out = Path(args.out)
    elif args.policy == SCRIPTED:
        out = Path("runs") / SCRIPTED / "play"
    elif Path(args.policy).suffix == ".onnx":
        out = run_dir_of(args.policy) / "play"
    else:
        out = run_dir_of(find_checkpoint(args.policy)) / "play"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot use {out} as the output directory: {err.strerror or err}") from err
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m forcegrip_rl.recipes.play", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--policy", required=True, help="checkpoint file, run directory, exported .onnx, or 'scripted' (no training)"
    )
    parser.add_argument(
        "--profile",
        default="ramp",
        help=f"{', '.join(PROFILES)}, or a file of trigger values (one per decision) (default: %(default)s)",
    )
    parser.add_argument(
        "--seconds",
        type=float_at_least(0.0, strict=True),
        default=10.0,
        help="length of a named profile [s] (default: %(default)s)",
    )
    parser.add_argument(
        "--worlds", type=int_at_least(1), default=4, help="worlds (hands) played side by side (default: %(default)s)"
    )
    parser.add_argument(
        "--object",
        dest="obj",
        default="random",
        metavar="OBJECT",
        help=f"object of every world: {', '.join(OBJECTS)} or a mesh file (.obj, .stl, .ply, ...; metres)",
    )
    parser.add_argument("--wrist-motion", action="store_true", help="random wrist motion (P3) instead of a still wrist")
    parser.add_argument(
        "--settle",
        type=float_at_least(0.0),
        default=1.0,
        help="seconds left out of the summary (hold, first grasp) (default: %(default)s)",
    )
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--seed", type=int, default=7, help="env seed (default: %(default)s)")
    parser.add_argument("--frame", choices=FRAMES, help="observation frame of an .onnx without its .onnx.json")
    parser.add_argument("--video", choices=VIDEO_FORMATS, help="render world 0 to play_<profile>.gif or .mp4")
    parser.add_argument(
        "--keyframes",
        type=int_at_least(0),
        help="PNG frames of world 0 at evenly spaced decisions (default: 4 with --video, else 0)",
    )
    parser.add_argument(
        "--out", help="output directory (default: <run dir>/play next to the policy; runs/scripted/play for scripted)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose(parser)
    args = parser.parse_args(argv)
    keyframes = args.keyframes if args.keyframes is not None else (4 if args.video else 0)
    try:
        out = _out_dir(args)
        stem = out / f"play_{profile_name(args.profile)}"
        quiet_warp(args.verbose)
        result = play(
            args.policy,
            args.profile,
            seconds=args.seconds,
            worlds=args.worlds,
            obj=args.obj,
            wrist_motion=args.wrist_motion,
            settle=args.settle,
            device=args.device,
            seed=args.seed,
            frame=args.frame,
            progress=not args.no_progress,
            video=Path(f"{stem}.{args.video}") if args.video else None,
            keyframes=keyframes,
            keyframe_stem=stem,
        )
        files = _write(result, out) + [Path(f) for f in result["rendered"]]
    except (ConfigError, RunError, ImportError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: nothing written", file=sys.stderr)
        return 130
    print(
        f"mean |grip - target| = {result['mean_abs_error_kgf']:.2f} kgf, r = {result['pearson_r']:.3f} "
        f"({result['episode_starts']} restarts); " + ", ".join(str(p) for p in files)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
