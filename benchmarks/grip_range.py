"""What grip forces the simulated hand can produce and regulate, without learning (issue: grip physics).

Per object set (training primitives, each type alone, the evaluation can), with the scripted
:class:`forcegrip_rl.control.GripController` and the wrist still:
- ``ceiling``: the object stays welded at its spawn pose for the whole run, with its true mass
  (``hold_mass_scale=1``, so its contacts are those of a released object), and every digit closes
  fully: the largest grip the contact model lets the drives produce on a 10 g object [kgf];
- ``closure``: the normal 0.5 s hold, then the controller asks for 15 kgf: median grip of the worlds
  still holding after 1.5 s, and the fraction holding (object within 10 cm of its spawn point);
- ``staircase``: after a 1 s grasp at 0 kgf, the target steps through 10 kgf x u for u = 0, 0.1, .., 1
  (1 s each); median |grip - target| per level after 0.3 s of settling (holding worlds), Pearson r
  of target vs grip over all those decisions, and the fraction still holding at the end.
- ``pinch``: the same staircase with :class:`forcegrip_rl.pinch_control.PinchController` (an antipodal
  pinch planned by kinematics, the wrist moving during a 1.5 s hold and still after it; holding: the
  object within 10 cm of where the plan put it; r also over the worlds whose plan reaches its contacts
  within 1 cm). Primitives and meshes (``--objects mesh --mesh FILE``: the file's mesh, drawn as the
  training objects are, rotation and offset).

    python benchmarks/grip_range.py --worlds 16 --out grip_range.json [--set contact_mass=None ...]
    python benchmarks/grip_range.py --objects training can --tests pinch --set physics_dt=1/480 \
        --set substeps=16 --set impratio=10.0 --hand drive_ke=10.0 --hand drive_kd=0.5   # c1_480hz's physics
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import time
from functools import partial

import torch
from benchmarks_common import emit

from forcegrip_rl.control import GripController, GripControllerConfig
from forcegrip_rl.envs.config import CAN_SIZE
from forcegrip_rl.pinch_control import PinchController, PinchControllerConfig
from forcegrip_rl.sim import HandConfig, HandSimulator, ObjectConfig, SimConfig

DT = 1.0 / 30.0
SETS = {
    "training": {},
    "sphere": {"types": ("sphere",)},
    "box": {"types": ("box",)},
    "cylinder": {"types": ("cylinder",)},
    "can": {
        "types": ("cylinder",),
        "fixed_size": CAN_SIZE,
        "random_rotation": False,
        "offset_min": (0.0, 0.0, 0.0),
        "offset_max": (0.0, 0.0, 0.0),
    },
    "mesh": {"types": ("mesh",)},  # the --mesh file, random rotation and offset as the training objects
}


def make_sim(objects: str, worlds: int, seed: int, overrides: dict, **kw) -> HandSimulator:
    sim_kw = {**overrides, **kw}
    return HandSimulator(SimConfig(num_worlds=worlds, seed=seed, object=ObjectConfig(**SETS[objects]), **sim_kw))


def pearson(t: torch.Tensor, g: torch.Tensor) -> float:
    """Pearson r of targets ``t`` and grips ``g`` (0 when either is constant or there are too few)."""
    return float(torch.corrcoef(torch.stack([t, g]))[0, 1]) if t.numel() > 2 and t.std() > 0 and g.std() > 0 else 0.0


def holding(sim: HandSimulator) -> torch.Tensor:
    return (sim.object_pos - sim.object_spawn_pos).norm(dim=1) < 0.1


def ceiling(objects: str, worlds: int, seed: int, overrides: dict) -> dict:
    sim = make_sim(objects, worlds, seed, overrides, hold_time=100.0, hold_mass_scale=1.0)
    ctrl = GripController(GripControllerConfig(hold_kgf=None), num_worlds=worlds, device=sim.torch_device)
    for _ in range(45):
        sim.step(ctrl.act(sim, torch.full((worlds,), 100.0, device=sim.torch_device)))
    g = sim.grip_kgf
    sim.cfg.on_overflow = "warn"
    overflow = sim.check_overflow()
    return {
        "median_kgf": float(g.quantile(0.5)),
        "max_kgf": float(g.max()),
        "non_finite_worlds": sim.diverged_count,
        "overflow_worlds": overflow,
        "max_contacts_per_world": sim.max_contacts_seen / worlds,
    }


def closure(objects: str, worlds: int, seed: int, overrides: dict) -> dict:
    sim = make_sim(objects, worlds, seed, overrides)
    ctrl = GripController(num_worlds=worlds, device=sim.torch_device)
    for _ in range(60):
        sim.step(ctrl.act(sim, torch.full((worlds,), 15.0, device=sim.torch_device)))
    hold = holding(sim)
    g = sim.grip_kgf[hold]
    return {"median_kgf": float(g.quantile(0.5)) if hold.any() else 0.0, "holding": float(hold.float().mean())}


def staircase(objects: str, worlds: int, seed: int, overrides: dict, f_max: float = 10.0, levels: int = 11) -> dict:
    sim = make_sim(objects, worlds, seed, overrides)
    ctrl = GripController(num_worlds=worlds, device=sim.torch_device)
    per_level = round(1.0 / DT)
    settle = round(0.3 / DT)
    for _ in range(per_level):  # hold + grasp at a light touch
        sim.step(ctrl.act(sim, torch.zeros(worlds, device=sim.torch_device)))
    targets, grips, masks, errors = [], [], [], []
    for k in range(levels):
        u = k / (levels - 1)
        target = torch.full((worlds,), f_max * u, device=sim.torch_device)
        level_err = []
        for i in range(per_level):
            sim.step(ctrl.act(sim, target))
            if i >= settle:
                hold = holding(sim)
                targets.append(target.clone())
                grips.append(sim.grip_kgf.clone())
                masks.append(hold)
                level_err.append(((sim.grip_kgf - target).abs())[hold])
        err = torch.cat(level_err)
        errors.append(float(err.median()) if err.numel() else float("nan"))
    t, g, m = torch.cat(targets), torch.cat(grips), torch.cat(masks)
    return {"median_abs_error_per_level": errors, "pearson_r": pearson(t[m], g[m]),
            "holding": float(holding(sim).float().mean())}  # fmt: skip


def pinch(
    objects: str,
    worlds: int,
    seed: int,
    overrides: dict,
    f_max: float = 10.0,
    levels: int = 11,
    config: PinchControllerConfig | None = None,
) -> dict:
    sim = make_sim(objects, worlds, seed, overrides, hold_time=1.5)
    ctrl = PinchController(config)
    ctrl.plan(sim)
    dev = sim.torch_device
    per_level, settle = round(1.0 / DT), round(0.3 / DT)
    for _ in range(round(1.5 / DT) + per_level):  # the hold (grasp), then 1 s at the least grip
        sim.step(ctrl.act(sim, torch.zeros(worlds, device=dev)))
    held = lambda: (sim.object_pos - ctrl.center).norm(dim=1) < 0.1
    targets, grips, masks, errors = [], [], [], []
    for k in range(levels):
        target = torch.full((worlds,), f_max * k / (levels - 1), device=dev)
        level_err = []
        for i in range(per_level):
            sim.step(ctrl.act(sim, target))
            if i >= settle:
                hold = held()
                targets.append(target.clone())
                grips.append(sim.grip_kgf.clone())
                masks.append(hold)
                level_err.append((sim.grip_kgf - target).abs()[hold])
        err = torch.cat(level_err)
        errors.append(float(err.median()) if err.numel() else float("nan"))
    t, g, m = torch.cat(targets), torch.cat(grips), torch.cat(masks)
    close = (ctrl.residual < 0.01).repeat(len(masks))  # worlds whose plan reaches its contacts within 1 cm
    return {
        "median_abs_error_per_level": errors,
        "pearson_r": pearson(t[m], g[m]),
        "pearson_r_plans_within_1cm": pearson(t[m & close], g[m & close]),
        "holding": float(held().float().mean()),
        "plan_residual_mm": [round(float(x) * 1000, 1) for x in ctrl.residual],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", type=int, default=16, help="worlds per object set")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--objects", nargs="+", default=list(SETS), choices=list(SETS))
    p.add_argument("--tests", nargs="+", default=["ceiling", "closure", "staircase"])
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="SimConfig override (Python literal or a/b)"
    )
    p.add_argument(
        "--hand", action="append", default=[], metavar="KEY=VALUE", help="HandConfig override (Python literal)"
    )
    p.add_argument(
        "--pinch",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="PinchControllerConfig override for --tests pinch (Python literal)",
    )
    p.add_argument("--mesh", metavar="FILE", help="the mesh file of --objects mesh (any format trimesh reads; metres)")
    p.add_argument("--out", default=None, help="append one JSON line per object set to this file")
    args = p.parse_args(argv)
    if ("mesh" in args.objects) != (args.mesh is not None):
        p.error("--objects mesh and --mesh FILE go together")
    if args.mesh:
        SETS["mesh"] = {**SETS["mesh"], "mesh_file": args.mesh}
    overrides = {"device": args.device}
    try:
        for item in args.set:
            key, _, value = item.partition("=")
            num, _, den = value.partition("/")
            overrides[key] = ast.literal_eval(num) / ast.literal_eval(den) if den else ast.literal_eval(value)
        if args.hand:
            hand = {k: ast.literal_eval(v) for k, _, v in (item.partition("=") for item in args.hand)}
            overrides["hand"] = HandConfig(**hand)
        pinch_kw = {k: ast.literal_eval(v) for k, _, v in (item.partition("=") for item in args.pinch)}
        if "partners" in pinch_kw:
            pinch_kw["partners"] = tuple(tuple(g) for g in pinch_kw["partners"])
        pinch_cfg = PinchControllerConfig(**pinch_kw)
    except (TypeError, ValueError, SyntaxError) as e:
        p.error(f"bad --set/--hand/--pinch value: {e}")
    tests = {"ceiling": ceiling, "closure": closure, "staircase": staircase, "pinch": partial(pinch, config=pinch_cfg)}
    for objects in args.objects:
        shown = {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v) for k, v in overrides.items()}
        row = {"objects": objects, "worlds": args.worlds, "seed": args.seed, "overrides": shown}
        if objects == "mesh":
            row["mesh_file"] = args.mesh
        if "pinch" in args.tests:
            row["pinch_config"] = dataclasses.asdict(pinch_cfg)
        for name in args.tests:
            t0 = time.perf_counter()
            row[name] = tests[name](objects, args.worlds, args.seed, overrides)
            row[name]["seconds"] = round(time.perf_counter() - t0, 1)
        emit(row, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
