"""Grip physics: the contact model lets a 10 g object be squeezed at 0-10+ kgf, contacts do not
change at release, object shapes use the configured gap, and new episodes start clear of the hand."""

import numpy as np
import pytest
import torch

from forcegrip_rl.control import GripController, GripControllerConfig
from forcegrip_rl.envs.config import CAN_SIZE
from forcegrip_rl.sim import HandSimulator, ObjectConfig, SimConfig

SPHERE = dict(types=("sphere",), fixed_size=(0.035, 0.035, 0.035), random_rotation=False)
CAN = dict(
    types=("cylinder",),
    fixed_size=CAN_SIZE,
    random_rotation=False,
    offset_min=(0.0, 0.0, 0.0),
    offset_max=(0.0, 0.0, 0.0),
)


def welded_full_closure(**kw) -> torch.Tensor:
    """Grip [kgf] after 45 decisions of full closure on an object welded at its spawn pose with its
    true mass (hold_mass_scale 1: its contacts are a released object's)."""
    sim = HandSimulator(
        SimConfig(num_worlds=4, hold_time=100.0, hold_mass_scale=1.0, object=ObjectConfig(**SPHERE), **kw)
    )
    ctrl = GripController(GripControllerConfig(hold_kgf=None), num_worlds=4)
    for _ in range(45):
        sim.step(ctrl.act(sim, torch.full((4,), 100.0)))
    return sim.grip_kgf


def test_full_closure_on_a_light_object_exceeds_12_kgf():
    grip = welded_full_closure()
    assert grip.quantile(0.5) > 12.0, grip
    # the object's own 10 g weights (the previous contact model) cap the grip near 1 kgf
    assert welded_full_closure(contact_mass=None).quantile(0.5) < 3.0


def test_contact_weights_do_not_change_at_release():
    sim = HandSimulator(SimConfig(num_worlds=2, object=ObjectConfig(**SPHERE)))
    mjm, body, dof = sim.solver.mjw_model, sim._mj_obj_body, sim._mj_obj_dof
    sim.step(torch.zeros(2, 23))
    assert bool(sim.held.all())
    held = (mjm.body_invweight0.numpy()[:, body].copy(), mjm.dof_invweight0.numpy()[:, dof : dof + 6].copy())
    for _ in range(16):
        sim.step(torch.zeros(2, 23))
    assert not bool(sim.held.any())
    released = (mjm.body_invweight0.numpy()[:, body], mjm.dof_invweight0.numpy()[:, dof : dof + 6])
    np.testing.assert_allclose(held[0], released[0], rtol=1e-6)
    np.testing.assert_allclose(held[1], released[1], rtol=1e-6)
    np.testing.assert_allclose(released[0][:, 0], 1.0 / sim.cfg.contact_mass, rtol=1e-6)
    assert np.all(sim._t_mj_body_mass.numpy()[:, body] == pytest.approx(sim.cfg.object.mass))  # true mass


def test_every_object_shape_has_the_configured_gap():
    cfg = SimConfig(num_worlds=2, rigid_gap=0.004)
    sim = HandSimulator(cfg)
    gap = sim.model.shape_gap.numpy().reshape(2, sim.shapes_per_world)
    np.testing.assert_allclose(gap[:, sim._obj_shape], 0.004)  # the object's collider (its variant's)
    np.testing.assert_allclose(gap[:, list(sim._capsules)], 0.004)


@pytest.mark.parametrize("objects", [{}, CAN], ids=["training", "can"])
def test_new_objects_start_clear_of_the_hand(objects):
    def first_grip(palm_clearance_y=None, **kw):
        obj = ObjectConfig(**objects, palm_clearance_y=palm_clearance_y)
        sim = HandSimulator(SimConfig(num_worlds=8, object=obj, **kw))
        grips = []
        for _ in range(2):
            sim.reset()
            sim.step(torch.zeros(8, 23))
            grips.append(sim.grip_kgf.clone())
        return torch.cat(grips)

    assert torch.all(first_grip() == 0.0)
    if not objects:  # the previous start (open pose, palm plane only): fingers inside some objects
        assert first_grip(spawn_clearance=None, initial_pose="open", palm_clearance_y=-0.04).max() > 1.0


def test_controller_closes_until_contact_then_regulates():
    sim = HandSimulator(SimConfig(num_worlds=2, hold_time=100.0, object=ObjectConfig(**SPHERE)))
    ctrl = GripController(GripControllerConfig(ramp_kgf=0.5, hold_kgf=None), num_worlds=2)
    a = ctrl.act(sim, torch.full((2,), 3.0))
    assert torch.all(a[:, [6, 7, 8]] == -1.0)  # nothing touched yet: full closing
    for _ in range(40):
        sim.step(ctrl.act(sim, torch.full((2,), 3.0)))
    assert torch.all((sim.grip_kgf - 3.0).abs() < 1.0), sim.grip_kgf
    assert torch.all(ctrl.command == 3.0)
    for _ in range(30):
        sim.step(ctrl.act(sim, torch.full((2,), 1.0)))
    assert torch.all((sim.grip_kgf - 1.0).abs() < 1.0), sim.grip_kgf


def test_mesh_objects_get_their_own_centre_of_mass_and_full_inertia():
    import trimesh

    box = trimesh.creation.box(extents=(0.03, 0.05, 0.07))
    moved = box.copy()
    moved.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1.0, 2.0, 0.5], point=[0, 0, 0]))
    moved.apply_translation([0.02, -0.01, 0.015])  # off-centre and rotated in its file's frame
    cfg = ObjectConfig(types=("mesh",), mesh=moved, random_rotation=False)
    sim = HandSimulator(SimConfig(num_worlds=2, object=cfg))
    b = sim._obj_body
    com = sim.model.body_com.numpy().reshape(2, -1, 3)[:, b]
    np.testing.assert_allclose(com, 0.0, atol=1e-9)  # the object frame sits at the centre of mass
    inertia = sim.model.body_inertia.numpy().reshape(2, -1, 3, 3)[:, b]
    want = np.sort(box.principal_inertia_components / box.mass * cfg.mass)
    for w in range(2):
        np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(inertia[w])), want, rtol=1e-4)
        np.testing.assert_allclose(inertia[w] - np.diag(np.diag(inertia[w])), 0.0, atol=1e-12)  # principal frame
    assert cfg.mesh.is_watertight and np.allclose(cfg.mesh.center_mass, 0.0, atol=1e-9)
    # new episodes start clear of the hand for meshes too, and nothing overflows
    sim.step(torch.zeros(2, 23))
    assert torch.all(sim.grip_kgf == 0.0) and sim.check_overflow() == 0


def test_open_meshes_are_refused_unless_their_convex_hull_is_asked_for():
    import trimesh

    cup = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    cup.update_faces(np.arange(len(cup.faces)) != 0)  # one face missing: not a solid
    with pytest.raises(ValueError, match="watertight"):
        ObjectConfig(types=("mesh",), mesh=cup)
    hull = ObjectConfig(types=("mesh",), mesh=cup, mesh_convex_hull=True).mesh
    assert hull.is_watertight and hull.volume == pytest.approx(0.04**3, rel=1e-6)


def test_a_point_set_stands_for_its_convex_hull(tmp_path, capsys):
    """A point cloud (in memory or as a file, e.g. a scan) is simulated as the convex hull of its
    points; points that span no volume are refused with the count."""
    import trimesh

    from forcegrip_rl.recipes.sources import mesh_object_overrides

    corners = trimesh.creation.box(extents=(0.03, 0.05, 0.04)).vertices
    inside = np.random.default_rng(0).uniform(-0.01, 0.01, size=(40, 3))
    points = np.concatenate([corners, inside])
    hull = ObjectConfig(types=("mesh",), mesh=points).mesh
    assert hull.is_watertight and hull.volume == pytest.approx(0.03 * 0.05 * 0.04, rel=1e-6)
    path = tmp_path / "scan.ply"
    trimesh.PointCloud(points).export(path)
    overrides = mesh_object_overrides(path)
    assert "48 points" in capsys.readouterr().err
    cfg = ObjectConfig(**overrides)
    assert cfg.mesh.volume == pytest.approx(hull.volume, rel=1e-6)
    sim = HandSimulator(SimConfig(num_worlds=1, object=cfg))
    assert sim.check_overflow() == 0
    flat = points.copy()
    flat[:, 2] = 0.0
    with pytest.raises(ValueError, match="48 points span no volume"):
        ObjectConfig(types=("mesh",), mesh=flat)
    trimesh.PointCloud(flat).export(tmp_path / "flat.ply")
    with pytest.raises(ValueError, match="flat.ply: its 48 points span no volume"):
        ObjectConfig(types=("mesh",), mesh_file=str(tmp_path / "flat.ply"))


def test_play_takes_a_mesh_file_as_the_object(tmp_path, capsys):
    import json

    import trimesh

    from forcegrip_rl.recipes.play import main as play_main

    path = tmp_path / "capsule.stl"
    trimesh.creation.capsule(height=0.05, radius=0.02).export(path)
    out = tmp_path / "play"
    args = ["--policy", "scripted", "--seconds", "1", "--worlds", "1", "--device", "cpu", "--settle", "0.5"]
    assert play_main([*args, "--object", str(path), "--out", str(out)]) == 0
    assert json.loads((out / "play_ramp.json").read_text())["object"] == str(path)
    for bad, message in ((tmp_path / "none.obj", "no such mesh file"), ("banana", "must be one of")):
        assert play_main([*args, "--object", str(bad), "--out", str(out)]) == 2
        assert message in capsys.readouterr().err
    huge = tmp_path / "mm.stl"
    trimesh.creation.box(extents=(40.0, 40.0, 40.0)).export(huge)
    assert play_main([*args, "--object", str(huge), "--out", str(out)]) == 2
    assert "in metres" in capsys.readouterr().err
