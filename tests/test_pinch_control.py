"""The scripted pinch oracle: the hand's torch kinematics agree with the simulator, and on the finer
physics (480 Hz, 10 N m/rad drives) the pinch keeps a released can and follows a grip staircase."""

import dataclasses
from pathlib import Path

import pytest
import torch

from forcegrip_rl.envs import make_sim_config
from forcegrip_rl.envs.config import CAN_SIZE
from forcegrip_rl.pinch_control import PinchController, PinchControllerConfig
from forcegrip_rl.recipes.config import load_config
from forcegrip_rl.sim import HandConfig, HandSimulator, ObjectConfig, SimConfig
from forcegrip_rl.sim.kinematics import HandKinematics

CAN = {
    "types": ("cylinder",),
    "fixed_size": CAN_SIZE,
    "random_rotation": False,
    "offset_min": (0.0, 0.0, 0.0),
    "offset_max": (0.0, 0.0, 0.0),
}
FINE = {"physics_dt": 1.0 / 480.0, "substeps": 16, "impratio": 10.0, "hand": HandConfig(drive_ke=10.0, drive_kd=0.5)}
"""recipes/c1_480hz.toml's physics."""


def _grasp(sim, ctrl):
    """Plan, then the 1.5 s hold (the grasp) and 1 s at the least grip."""
    ctrl.plan(sim)
    zero = torch.zeros(sim.num_worlds)
    for _ in range(45 + 30):
        sim.step(ctrl.act(sim, zero))


def _hold_level(sim, ctrl, level):
    """1 s at ``level`` kgf: the median |grip - level| after 0.3 s of settling, as the issue measures [kgf],
    and which worlds still hold the object (W,)."""
    grips = []
    for i in range(30):
        sim.step(ctrl.act(sim, torch.full((sim.num_worlds,), level)))
        if i >= 9:
            grips.append(sim.grip_kgf.clone())
    return (torch.stack(grips) - level).abs().median(), (sim.object_pos - ctrl.center).norm(dim=1) < 0.1


def test_hand_kinematics_matches_the_simulators_fingertips():
    sim = HandSimulator(SimConfig(num_worlds=3, seed=1, hold_time=100.0))
    q_start = sim.dof_pos.clone()
    g = torch.Generator().manual_seed(0)
    for _ in range(25):
        sim.step(torch.rand(3, 23, generator=g) * 2 - 1)
    q = sim.dof_pos.clone()
    assert (q - q_start).abs().max() > 0.3  # a pose well away from the start
    err = (HandKinematics().tips(q) - sim.tip_pos).norm(dim=-1).max()
    assert err < 1e-5, f"fingertips differ by {float(err) * 1000:.4f} mm"
    # the capsule ends are points on the bodies: a distal capsule's end lies near its fingertip
    ends = HandKinematics().capsule_ends(q)[:, [4, 7, 10, 13, 16]]
    assert (ends - sim.tip_pos).norm(dim=-1).max() < 0.02


def test_pinch_keeps_a_released_can_and_follows_a_staircase_on_the_fine_physics():
    W = 4
    sim = HandSimulator(SimConfig(num_worlds=W, seed=4, hold_time=1.5, object=ObjectConfig(**CAN), **FINE))
    ctrl = PinchController()
    _grasp(sim, ctrl)
    assert ctrl.residual.max() < 0.01  # every plan reaches its contacts within 1 cm
    for level in (2.0, 4.0, 6.0, 8.0, 10.0):
        err, held = _hold_level(sim, ctrl, level)
        assert held.all(), f"lost the can at {level} kgf: {held.tolist()}"
        assert err < 1.0, f"|grip - {level}| median {float(err):.2f} kgf"
    # a contact pose that squeezes by itself (every contact point 6 mm inside the can) and no grip asked for:
    # the integral pulls the tips back, down to min_push_kgf (below zero push) and no further; there the grip
    # still exceeds the command (2.2-2.5 kgf without the back-off), so the contact pose backs off until the
    # grip is the least one, min_kgf; the can stays in the hand, and a grip asked for again is followed
    ctrl.advance += 0.006
    zero = torch.zeros(W)
    pushes = []
    for _ in range(60):
        sim.step(ctrl.act(sim, zero))
        pushes.append(ctrl.push_kgf.clone())
    cfg = ctrl.cfg
    assert abs(float(torch.stack(pushes).min()) - cfg.min_push_kgf) < 1e-6 < -cfg.min_push_kgf
    assert ((sim.grip_kgf - cfg.min_kgf).abs() < 0.2).all(), f"grip {sim.grip_kgf.tolist()} kgf"
    assert (ctrl.opening > 0).all() and (ctrl.opening <= cfg.max_open).all()
    assert ((sim.object_pos - ctrl.center).norm(dim=1) < 0.1).all()
    err, held = _hold_level(sim, ctrl, 4.0)
    assert err < 1.0 and held.all()


def test_tip_admittance_advances_tips_short_of_the_surface_and_freezes_at_the_release():
    W = 2
    sim = HandSimulator(SimConfig(num_worlds=W, seed=4, hold_time=1.5, object=ObjectConfig(**CAN), **FINE))
    cfg = PinchControllerConfig()
    ctrl = PinchController(cfg)
    ctrl.plan(sim)
    zero = torch.zeros(W)
    for _ in range(round(cfg.contact_time * 30)):  # the tips wait at the pre-grasp, 2 cm off the surface
        sim.step(ctrl.act(sim, zero))
    assert float(ctrl.advance.abs().max()) == 0.0
    sim.step(ctrl.act(sim, zero))  # the first decision towards the contact: no tip touches yet
    share = torch.tensor([0.5, 0.25, 0.25]) * cfg.hold_kgf * 9.81  # thumb, two partners [N]
    assert torch.allclose(ctrl.advance, cfg.tip_admittance * share.expand(W, 3), atol=1e-7)
    while bool(sim.held.any()):
        sim.step(ctrl.act(sim, zero))
    frozen = ctrl.advance.clone()
    assert frozen.abs().max() <= cfg.tip_travel
    for _ in range(5):
        sim.step(ctrl.act(sim, torch.full((W,), 5.0)))
    assert torch.equal(ctrl.advance, frozen)


def test_pinch_controller_refuses_what_it_cannot_grasp():
    with pytest.raises(ValueError, match="one size"):
        PinchControllerConfig(partners=((1, 2), (3,)))
    with pytest.raises(ValueError, match="tip_admittance"):
        PinchControllerConfig(tip_admittance=-1.0)
    with pytest.raises(ValueError, match="open_gain"):
        PinchControllerConfig(max_open=-0.01)
    with pytest.raises(ValueError, match="push_time"):
        PinchController().plan(HandSimulator(SimConfig(num_worlds=1, hold_time=0.5)))
    with pytest.raises(RuntimeError, match="plan"):
        PinchController().act(HandSimulator(SimConfig(num_worlds=1)), 1.0)


def test_pinch_follows_the_can_on_the_stiff_recipes_default_step_rate():
    # recipes/c1_stiff.toml: the default 120 Hz steps, with the stiffer drives and friction
    env_cfg = load_config(Path(__file__).resolve().parents[1] / "recipes" / "c1_stiff.toml").env
    W = 4
    sim_cfg = make_sim_config(dataclasses.replace(env_cfg, object_shape="can"), W, "cpu", seed=0)
    assert sim_cfg.substeps == 4 and sim_cfg.object.fixed_size == CAN_SIZE
    sim = HandSimulator(dataclasses.replace(sim_cfg, hold_time=1.5))
    ctrl = PinchController()
    _grasp(sim, ctrl)
    for level in (2.0, 6.0, 10.0):
        err, held = _hold_level(sim, ctrl, level)
        assert held.all(), f"lost the can at {level} kgf: {held.tolist()}"
        assert err < 1.0, f"|grip - {level}| median {float(err):.2f} kgf"


def test_pinch_follows_a_mesh_object_that_no_primitive_describes():
    """A hexagonal prism given as a triangle mesh (the shapes of unseen objects): the plan reads the mesh's
    distance field, and on recipes/c1_stiff.toml's physics the pinch keeps the released prism and follows
    the grip (measured: errors 0.003-0.18 kgf at 1..10 kgf over 4 worlds)."""
    import trimesh

    env_cfg = load_config(Path(__file__).resolve().parents[1] / "recipes" / "c1_stiff.toml").env
    W = 2
    sim_cfg = make_sim_config(dataclasses.replace(env_cfg, object_shape="can"), W, "cpu", seed=0)
    prism = trimesh.creation.cylinder(radius=0.03, height=0.11, sections=6)
    obj = ObjectConfig(**{**CAN, "types": ("mesh",), "fixed_size": None}, mesh=prism)
    sim = HandSimulator(dataclasses.replace(sim_cfg, hold_time=1.5, object=obj))
    assert (sim.object_type == 3).all()
    ctrl = PinchController()
    _grasp(sim, ctrl)
    assert ctrl.residual.max() < 0.01
    for level in (2.0, 6.0, 10.0):
        err, held = _hold_level(sim, ctrl, level)
        assert held.all(), f"lost the prism at {level} kgf: {held.tolist()}"
        assert err < 1.0, f"|grip - {level}| median {float(err):.2f} kgf"
