"""Physics facts of the simulated ForceGrip hand (real SolverMuJoCo on CPU, a few worlds)."""

import math
import warnings

import numpy as np
import pytest
import torch

from forcegrip_rl.assets import load_hand_spec
from forcegrip_rl.sim import GRAVITY, HandSimulator, ObjectConfig, SimConfig
from forcegrip_rl.sim.hand import HandConfig
from forcegrip_rl.sim.rotations import quat_apply, quat_conj

SPHERE = dict(
    types=("sphere",),
    fixed_size=(0.035, 0.035, 0.035),
    random_rotation=False,
    offset_min=(0.0, 0.0, 0.0),
    offset_max=(0.0, 0.0, 0.0),
)


def make(n=2, **kw):
    obj = kw.pop("object", ObjectConfig())
    return HandSimulator(SimConfig(num_worlds=n, object=obj, **kw))


def test_model_facts():
    spec = load_hand_spec()
    sim = make(1, initial_pose="zero", initial_noise_deg=0.0, random_wrist_rotation=False)
    assert sim.bodies_per_world == 19  # wrist + 17 links + object
    assert sim.dofs_per_world == 6 + 23 + 6
    assert len(sim._capsules) == 19
    np.testing.assert_allclose(sim.dof_lower.numpy(), spec.dof_lower, atol=1e-6)
    # zero-pose forward kinematics matches the spec's bone positions (1 mm)
    np.testing.assert_allclose(sim.joint_pos[0].numpy(), spec.zero_body_pos_in_wrist[1:], atol=1e-3)
    sense = np.array(
        [
            p["position_in_wrist_at_zero_m"]
            for p in __import__("forcegrip_rl.assets", fromlist=["x"]).load_hand_json()["sense_points"]
        ]
    )
    np.testing.assert_allclose(sim.tip_pos[0].numpy(), sense[18:], atol=1e-3)
    # no hand-hand collisions: every capsule pair is filtered
    pairs = sim.model.shape_collision_filter_pairs
    caps = sim._capsules
    assert all((min(a, b), max(a, b)) in pairs for i, a in enumerate(caps) for b in caps[i + 1 :])


def test_released_object_falls_under_open_hand():
    sim = make(2, object=ObjectConfig(**SPHERE), random_wrist_rotation=False, initial_noise_deg=0.0)
    z0 = sim.object_pos_w[:, 2].clone()
    for _ in range(15):  # 0.5 s hold
        sim.step(torch.zeros(2, 23))
    assert torch.allclose(sim.object_pos_w[:, 2], z0, atol=5e-4), "object must be held during hold_time"
    for _ in range(9):  # 0.3 s free fall: 0.5 g t^2 = 0.44 m
        sim.step(torch.zeros(2, 23))
    drop = z0 - sim.object_pos_w[:, 2]
    assert torch.all(drop > 0.3), drop


def test_closing_hand_grip_grows_on_held_object(flexion_mask):
    sim = make(2, object=ObjectConfig(**SPHERE), initial_noise_deg=0.0, hold_time=1.0)
    a = torch.zeros(2, 23)
    a[:, flexion_mask] = -0.3
    grips = []
    for _ in range(24):  # the object starts clear of the hand: the fingers reach it after a few decisions
        sim.step(a)
        grips.append(sim.grip_kgf.clone())
    assert torch.all(grips[12] > 0.05), grips[12]
    assert torch.all(grips[23] > 1.5 * grips[12]), (grips[12], grips[23])
    # total grip equals the sum of the 19 capped force magnitudes
    torch.testing.assert_close(sim.grip_kgf, sim.contact_force.norm(dim=-1).sum(-1) / GRAVITY)


def test_solver_stats_average_each_decisions_mean_and_max_over_worlds(flexion_mask):
    """The per-epoch solver statistics training logs: what a GPU step pays is the max over worlds."""
    sim = make(3, object=ObjectConfig(**SPHERE), initial_noise_deg=0.0, hold_time=0.2, solver_iterations=6)
    a = torch.zeros(3, 23)
    a[:, flexion_mask] = -0.4
    a[0] = 0.3  # one world opens while the others close on the sphere: the worlds differ
    sim.pop_solver_stats()
    means, maxes = [], []
    for _ in range(20):
        sim.step(a)
        it = sim.solver.mjw_data.solver_niter.numpy().astype(float)
        means.append(it.mean())
        maxes.append(it.max())
    stats = sim.pop_solver_stats()
    assert stats["solver_iters_mean"] == pytest.approx(np.mean(means), rel=1e-5)
    assert stats["solver_iters_step_max"] == pytest.approx(np.mean(maxes), rel=1e-5)
    assert stats["solver_iters_mean"] < stats["solver_iters_step_max"] <= 6  # the cap holds
    assert all(math.isnan(v) for v in sim.pop_solver_stats().values())  # reset by the read


def test_limits_hold_under_maximal_actions():
    sim = make(2, object=ObjectConfig(**SPHERE))
    for sign in (1.0, -1.0):
        for _ in range(25):
            sim.step(torch.full((2, 23), 5.0 * sign))  # clipped to [-1, 1]
            assert torch.all(sim.dof_target <= sim.dof_upper + 1e-6)
            assert torch.all(sim.dof_target >= sim.dof_lower - 1e-6)
            assert torch.all(sim.last_delta.abs() <= math.radians(5.0) + 1e-6)
        slack = math.radians(3.0)  # soft limit constraint
        assert torch.all(sim.dof_pos <= sim.dof_upper + slack)
        assert torch.all(sim.dof_pos >= sim.dof_lower - slack)


def test_previous_action_is_the_demos_clamped_action_not_the_applied_change():
    """The demo's previousAction is the action clamped to +-5 deg, before the joint-limit clamp
    (ForceGrip HandMLAgent.cs l.261-275); the target itself stops at the limit (TrainUtilities.cs
    l.38-39), and our velocity target is the applied change / decision_dt (0 at the limit)."""
    sim = make(1, object=ObjectConfig(**SPHERE), initial_noise_deg=0.0)
    down = torch.full((1, 23), -1.0)
    for _ in range(40):  # every target reaches its lower limit (the widest range is 110 deg)
        sim.step(down)
    assert torch.equal(sim.dof_target, sim.dof_lower[None])
    before = sim.dof_target.clone()
    a = torch.full((1, 23), -0.6)
    a[0, 0] = 0.4  # this one moves off its limit
    sim.step(a)
    torch.testing.assert_close(sim.last_delta, a * math.radians(5.0))
    applied = sim.dof_target - before
    assert torch.all(applied[0, 1:] == 0.0) and float(applied[0, 0]) == pytest.approx(math.radians(2.0), abs=1e-6)
    torch.testing.assert_close(sim._t_target_qd, applied / sim.cfg.decision_dt)


def test_partial_reset_leaves_other_worlds_untouched(flexion_mask):
    """Resetting world 1 leaves worlds 0 and 2 bit-identical, now and in later physics steps."""
    ref, sim = make(3), make(3)
    a = torch.zeros(3, 23)
    a[:, flexion_mask] = -0.4
    jq = lambda s: s._torch_state(s.state_0)[0].clone()
    for _ in range(16):
        ref.step(a)
        sim.step(a)
    before = jq(sim)
    size_before = sim.object_size.clone()
    sim.reset(torch.tensor([False, True, False]))
    after = jq(sim)
    assert torch.equal(after[[0, 2]], before[[0, 2]])
    assert not torch.equal(after[1], before[1])
    assert torch.equal(sim.object_size[[0, 2]], size_before[[0, 2]])
    assert bool(sim.held[1]) and not bool(sim.held[0])
    for _ in range(5):
        ref.step(a)
        sim.step(a)
    assert torch.equal(jq(sim)[[0, 2]], jq(ref)[[0, 2]])
    assert torch.equal(sim.contact_force[[0, 2]], ref.contact_force[[0, 2]])


def test_new_episodes_follow_the_sampling_ranges():
    """Objects, wrist and hand pose of new episodes (drawn and written by the reset kernel) honour
    ObjectConfig and SimConfig, read back through forward kinematics and the model's arrays."""
    cfg = ObjectConfig()
    n = 8
    sim = make(n, seed=3)
    t, size = sim.object_type, sim.object_size
    assert set(t.tolist()) <= {0, 1, 2} and len(set(t.tolist())) > 1
    lo, hi = (cfg.base_half_size * s for s in cfg.scale_range)
    assert torch.all((size >= lo - 1e-7) & (size <= hi + 1e-7))
    assert torch.equal(size[t == 2, 0], size[t == 2, 1])  # tied radial scale
    # the wrist starts at the origin with a unit rotation; the object sits at its spawn pose
    assert torch.allclose(sim.wrist_pos_w, torch.zeros(n, 3))
    assert torch.allclose(sim.wrist_quat_w.norm(dim=1), torch.ones(n), atol=1e-6)
    assert torch.allclose(sim.object_pos, sim.object_spawn_pos, atol=1e-6)
    base, omin, omax = (torch.tensor(v) for v in (cfg.base_position, cfg.offset_min, cfg.offset_max))
    p = sim.object_spawn_pos
    for k in (0, 2):
        assert torch.all((p[:, k] >= base[k] + omin[k] - 1e-6) & (p[:, k] <= base[k] + omax[k] + 1e-6))
    # the spawn clearance only moves an object away from the palm (wrist -y), never up or sideways
    assert torch.all(p[:, 1] <= base[1] + omax[1] + 1e-6)
    # mass properties of the object body: the configured mass, solid-body inertia
    b = sim._obj_body
    mass = sim.model.body_mass.numpy().reshape(n, -1)[:, b]
    np.testing.assert_allclose(mass, cfg.mass, rtol=1e-6)
    inertia = sim.model.body_inertia.numpy().reshape(n, -1, 3, 3)[:, b]
    a2 = size.numpy() ** 2
    for w in range(n):
        if t[w] == 2:
            side = cfg.mass * (3 * a2[w, 0] + 4 * a2[w, 2]) / 12
            want = [side, side, cfg.mass * a2[w, 0] / 2]
        else:
            k = cfg.mass / (5.0 if t[w] == 0 else 3.0)
            want = k * np.array([a2[w, 1] + a2[w, 2], a2[w, 0] + a2[w, 2], a2[w, 0] + a2[w, 1]])
        np.testing.assert_allclose(np.diag(inertia[w]), want, rtol=1e-5)
    # initial hand pose within the noise of the open pose and inside the limits; targets equal it
    noise = math.radians(SimConfig().initial_noise_deg)
    assert torch.all((sim.dof_pos - sim._init_pose).abs() <= noise + 1e-6)
    assert torch.all((sim.dof_pos >= sim.dof_lower - 1e-6) & (sim.dof_pos <= sim.dof_upper + 1e-6))
    assert torch.equal(sim.dof_target, sim.dof_pos) and bool(sim.held.all())


def test_resets_are_seeded():
    a, b = make(2, seed=7), make(2, seed=7)
    assert torch.equal(a.object_size, b.object_size) and torch.equal(a.wrist_quat_w, b.wrist_quat_w)
    c = make(2, seed=8)
    assert not torch.equal(a.object_size, c.object_size)


def test_episode_groups_share_one_draw_per_block():
    """Worlds of a block start the same episode, block b's is world b's of the ungrouped simulator with
    the same seed, and identical inputs keep a block's worlds identical (a search over candidate
    controls on one scene relies on both)."""
    single, grouped = make(2, seed=5), make(6, seed=5, episode_group=3)
    for name in ("object_size", "object_type", "object_pos", "object_quat", "dof_pos", "wrist_quat_w"):
        a, b = getattr(single, name), getattr(grouped, name)
        assert torch.equal(b, a.repeat_interleave(3, 0)), name
    close = -torch.ones(2, 23)
    for _ in range(12):  # closing on the held object
        single.step(close)
        grouped.step(close.repeat_interleave(3, 0))
    assert float(single.grip_kgf.max()) > 1.0
    assert torch.equal(grouped.grip_kgf, single.grip_kgf.repeat_interleave(3))
    assert torch.equal(grouped.object_pos, single.object_pos.repeat_interleave(3, 0))
    grouped.reset()
    assert torch.equal(grouped.object_size[0::3], grouped.object_size[2::3])
    assert not torch.equal(grouped.object_size[0], grouped.object_size[3])
    with pytest.raises(ValueError, match="episode_group"):
        SimConfig(num_worlds=4, episode_group=3)


def test_wrist_follows_commanded_trajectory():
    sim = make(2, random_wrist_rotation=False)
    S, dt = sim.cfg.substeps, sim.cfg.physics_dt
    v = torch.tensor([[0.1, 0.0, 0.0], [0.0, -0.2, 0.05]])
    for k in range(3):
        t = (k * S + torch.arange(1, S + 1)) * dt
        sim.wrist_traj["pos"].copy_(v[:, None, :] * t[None, :, None])
        sim.wrist_traj["lin_vel"].copy_(v[:, None, :].expand(2, S, 3))
        sim.step(torch.zeros(2, 23))
    torch.testing.assert_close(sim.wrist_pos_w, v * 3 * S * dt, atol=1e-6, rtol=0)
    # the hand moves with it: joint positions in the wrist frame barely change
    assert float(sim.body_pos_w[:, 5, 0].sub(sim.wrist_pos_w[:, 0]).abs().max()) < 0.5


PALM_UP = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))  # Rx(-90 deg): the palm's normal (wrist -y) up


@pytest.mark.parametrize("wrist_mass", [10.0, 0.0])
def test_a_moving_palm_carries_what_rests_on_it(wrist_mass):
    """A box resting on an upturned palm while the wrist slides along the palm at 5 cm/s for 1 s.
    With the wrist's mass (the default) friction carries it: the palm's velocity reaches MuJoCo. A
    massless wrist is a MuJoCo mocap body, moved with zero velocity: the box is braked, left behind
    and falls (the documented cost of ``wrist_mass = 0``)."""
    box = ObjectConfig(
        types=("box",),
        fixed_size=(0.02, 0.02, 0.02),
        random_rotation=False,
        base_position=(-0.05, -0.055, 0.0),
        offset_min=(0.0, 0.0, 0.0),
        offset_max=(0.0, 0.0, 0.0),
    )
    sim = make(
        1,
        object=box,
        hand=HandConfig(wrist_mass=wrist_mass),
        random_wrist_rotation=False,
        wrist_rotation=PALM_UP,
        initial_pose="open",
        initial_noise_deg=0.0,
        hold_time=0.1,
    )
    assert sim.gravity_dir[0, 1] > 9.8  # gravity points into the palm (wrist +y)
    for _ in range(30):
        sim.step(torch.zeros(1, 23))
    rest = sim.object_pos[0].clone()
    assert sim.grip_kgf[0] > 0.005  # resting on the palm (its weight: 0.01 kgf)
    v = quat_apply(sim.wrist_quat_w[0], torch.tensor([0.0, 0.0, 0.05]))  # along the palm, world frame
    S, dt = sim.cfg.substeps, sim.cfg.physics_dt
    for _ in range(30):
        p0 = sim.wrist_pos_w[0].clone()
        sim.wrist_traj["pos"][0] = p0 + v * dt * torch.arange(1, S + 1)[:, None]
        sim.wrist_traj["lin_vel"][0] = v
        sim.step(torch.zeros(1, 23))
    torch.testing.assert_close(sim.wrist_pos_w[0], v * 30 * S * dt, atol=1e-4, rtol=0)  # it moved 5 cm
    slip = float((sim.object_pos[0] - rest).norm())
    carried = slip < 0.005 and float(sim.grip_kgf[0]) > 0.005
    assert carried == (wrist_mass > 0.0), (slip, float(sim.grip_kgf[0]))


def test_a_turning_wrist_moves_its_links_about_the_wrist_origin():
    """Wrist spinning at 3 rad/s about world z through its origin: each link's velocity is omega x its
    centre of mass's offset from the wrist origin (the trajectory's velocity is the origin's; a free
    joint's is its centre of mass's, which for a wrist with mass was 5 cm off: 0.15 m/s wrong)."""
    away = ObjectConfig(**{**SPHERE, "base_position": (0.0, -0.5, 0.0)})  # out of the fingers' sweep
    sim = make(1, object=away, random_wrist_rotation=False, initial_noise_deg=0.0)
    S, dt, omega = sim.cfg.substeps, sim.cfg.physics_dt, 3.0
    for k in range(4):
        t = (k * S + torch.arange(1, S + 1)) * dt
        sim.wrist_traj["quat"][0] = torch.stack([0 * t, 0 * t, torch.sin(omega * t / 2), torch.cos(omega * t / 2)], -1)
        sim.wrist_traj["ang_vel"][0] = torch.tensor([0.0, 0.0, omega])
        sim.step(torch.zeros(1, 23))
    com = torch.as_tensor(sim.model.body_com.numpy()[1:18])  # the links' centres of mass, body frames
    com_w = sim.body_pos_w[0, 1:] + quat_apply(sim.body_quat_w[0, 1:], com) - sim.wrist_pos_w[0]
    expected_w = torch.linalg.cross(torch.tensor([0.0, 0.0, omega]).expand_as(com_w), com_w)
    expected = quat_apply(quat_conj(sim.wrist_quat_w[0]).expand(17, 4), expected_w)  # wrist frame, as link_vel
    assert float((sim.link_vel[0] - expected).norm(dim=-1).max()) < 0.02, (sim.link_vel[0] - expected).norm(dim=-1)


def test_finger_links_do_not_feel_gravity_as_in_the_spec():
    """The spec's links do not use gravity: held at their targets, the joints stay on them; with
    ``link_gravity`` they sag under the default drives."""
    sag = []
    for gravity in (False, True):
        sim = make(2, initial_noise_deg=0.0, hand=HandConfig(link_gravity=gravity))
        for _ in range(30):
            sim.step(torch.zeros(2, 23))
        sag.append(math.degrees(float((sim.dof_pos - sim._t_target).abs().max())))
    assert sag[0] < 0.01 and sag[1] > 0.1, sag


def test_a_mesh_collider_bounds_contain_the_whole_mesh():
    """The broad phase's box of a mesh object (and its bounding radius) contains every vertex: a
    cone's centre of mass is not its box's centre, so a box centred there with the mesh's half size
    missed the apex's contacts."""
    import trimesh

    cone = trimesh.creation.cone(radius=0.02, height=0.08, sections=32)
    sim = make(1, object=ObjectConfig(types=("mesh",), mesh=cone))
    v = np.asarray(sim.cfg.object.mesh.vertices)  # in its principal frame, as simulated
    r = sim.object_shape_row
    lower, upper = sim.model.shape_collision_aabb_lower.numpy()[r], sim.model.shape_collision_aabb_upper.numpy()[r]
    assert np.all(lower <= v.min(0) + 1e-6) and np.all(upper >= v.max(0) - 1e-6), (lower, upper, v.min(0), v.max(0))
    assert sim.model.shape_collision_radius.numpy()[r] >= np.linalg.norm(v, axis=1).max() - 1e-6


def test_contact_forces_are_in_the_wrist_frame(flexion_mask):
    """Same object and hand in the wrist frame, different wrist rotations: the wrist-frame forces
    agree, the world-frame ones do not."""
    sim = make(3, object=ObjectConfig(**SPHERE), initial_noise_deg=0.0, hold_time=1.0)
    a = torch.zeros(3, 23)
    a[:, flexion_mask] = -0.3
    for _ in range(24):  # the object starts clear of the hand
        sim.step(a)
    f = sim.contact_force
    assert float(f.norm(dim=-1).sum(-1).min()) > 1.0
    rel = (f[1:] - f[0]).norm(dim=-1).sum(-1) / f[0].norm(dim=-1).sum()
    assert torch.all(rel < 0.35), rel
    world = quat_apply(sim.wrist_quat_w[:, None, :], f)
    rel_world = (world[1:] - world[0]).norm(dim=-1).sum(-1) / f[0].norm(dim=-1).sum()
    assert torch.all(rel_world > 0.5), rel_world


def test_impratio_reaches_the_solver():
    for ratio in (1.0, 10.0):
        opt = make(1, impratio=ratio).solver.mjw_model.opt
        assert float(np.asarray(opt.impratio_invsqrt.numpy()).ravel()[0]) == pytest.approx(ratio**-0.5)


def test_bad_inputs_raise_clear_errors():
    sim = make(2)
    bad = torch.zeros(2, 23)
    bad[1, 3] = float("nan")
    with pytest.raises(ValueError, match="non-finite action"):
        sim.step(bad)
    with pytest.raises(ValueError, match="shape"):
        sim.step(torch.zeros(2, 22))
    with pytest.raises(ValueError, match="bool tensor with 2 entries"):
        sim.reset(torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="bool tensor with 2 entries"):
        sim.reset(torch.tensor([True, False, True]))
    with pytest.raises(ValueError, match="num_worlds"):
        SimConfig(num_worlds=0)
    with pytest.raises(ValueError, match="initial_pose"):
        SimConfig(initial_pose="fist")
    with pytest.raises(ValueError, match="impratio"):
        SimConfig(impratio=0.0)
    with pytest.raises(ValueError, match="types"):
        ObjectConfig(types=("torus",))
    with pytest.raises(ValueError, match="overflow_check_every"):
        SimConfig(overflow_check_every=0)
    with pytest.raises(ValueError, match="rigid_gap"):
        SimConfig(rigid_gap=-0.01)
    with pytest.raises(ValueError, match="wrist_rotation"):
        SimConfig(wrist_rotation=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="jacobian"):
        SimConfig(jacobian="banded")
    with pytest.raises(ValueError, match="HandConfig.massless_link_mass must be > 0"):
        HandConfig(massless_link_mass=0.0)
    with pytest.raises(ValueError, match="HandConfig.drive_ke must be >= 0"):
        HandConfig(drive_ke=-3.0)
    with pytest.raises(ValueError, match="ObjectConfig.friction"):
        ObjectConfig(friction=-1.0)
    with pytest.raises(ValueError, match="ObjectConfig.fixed_size"):
        ObjectConfig(fixed_size=(0.02, 0.0, 0.02))


def test_overflow_is_reported():
    from forcegrip_rl.sim import ContactOverflowError

    sim = make(
        2,
        object=ObjectConfig(**SPHERE),
        contacts_per_world=1,
        overflow_check_every=1,
        initial_pose="zero",
        initial_noise_deg=0.0,
    )
    a = torch.full((2, 23), -1.0)
    with pytest.raises(ContactOverflowError, match="contacts_per_world"):
        for _ in range(15):
            sim.step(a)


def test_an_object_without_spawn_clearance_is_reported():
    """A clearance the 20 cm search cannot reach leaves the object out of reach: counted and warned
    about at the next check, not silent."""
    sim = make(2, spawn_clearance=0.5)
    with pytest.warns(RuntimeWarning, match="2 new object.s. found no spawn clearance of 0.5 m"):
        sim.check_overflow()
    assert sim.unclear_spawn_count == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default clearance is found: no warning
        make(2).check_overflow()


def test_diverged_world_is_flagged_and_recovers_at_reset():
    """A non-finite physics state is detected per world, warned about, and cleared by a reset."""
    sim = make(2)
    sim.step(torch.zeros(2, 23))
    jq = sim._torch_state(sim.state_0)[0]
    jq[1, sim._finger_coord + 6] = float("nan")  # corrupt a finger joint of world 1
    sim.step(torch.zeros(2, 23))
    assert sim.diverged.tolist() == [False, True]
    with pytest.warns(RuntimeWarning, match="non-finite"):
        sim.check_overflow()
    sim.reset(torch.tensor([False, True]))
    assert not bool(sim.diverged.any())
    for _ in range(3):
        sim.step(torch.zeros(2, 23))
    assert torch.isfinite(sim._torch_state(sim.state_0)[0]).all()


def test_integrate_wrist_is_semi_implicit_euler():
    """The wrist kernel against a step-by-step reference: v += a dt (only where moving), p += v dt,
    q <- exp(omega dt) q (normalized); final velocities written back."""
    import warp as wp

    from forcegrip_rl.sim.kernels import integrate_wrist
    from forcegrip_rl.sim.rotations import quat_mul

    wp.init()
    g = torch.Generator().manual_seed(0)
    n, S, dt = 3, 4, 1.0 / 120.0
    lin, ang = torch.randn(n, S, 3, generator=g), 20.0 * torch.randn(n, S, 3, generator=g)
    moving = torch.tensor([True, False, True])
    q0 = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    body_q = torch.cat([torch.randn(n, 2, 3, generator=g), q0[:, None].expand(n, 2, 4)], -1).contiguous()
    v0, w0 = torch.randn(n, 3, generator=g), torch.randn(n, 3, generator=g)
    v, w = v0.clone(), w0.clone()
    traj = {k: torch.zeros(n, S, 4 if k == "quat" else 3) for k in ("pos", "quat", "lin_vel", "ang_vel")}
    v3 = lambda t: wp.from_torch(t, dtype=wp.vec3)
    wp.launch(
        integrate_wrist,
        dim=n,
        inputs=[
            v3(lin),
            v3(ang),
            wp.from_torch(moving.view(torch.uint8), dtype=wp.uint8),
            wp.from_torch(body_q, dtype=wp.transform),
            dt,
        ],
        outputs=[
            v3(v),
            v3(w),
            v3(traj["pos"]),
            wp.from_torch(traj["quat"], dtype=wp.quat),
            v3(traj["lin_vel"]),
            v3(traj["ang_vel"]),
        ],
        device="cpu",
    )
    p, q, rv, rw = body_q[:, 0, :3].clone(), q0.clone(), v0.clone(), w0.clone()
    for s in range(S):
        m = moving[:, None]
        rv = torch.where(m, rv + lin[:, s] * dt, rv)
        rw = torch.where(m, rw + ang[:, s] * dt, rw)
        p = p + rv * dt
        r = rw * dt
        angle = r.norm(dim=-1, keepdim=True)
        dq = torch.cat([r * torch.sin(0.5 * angle) / angle, torch.cos(0.5 * angle)], -1)
        q = torch.nn.functional.normalize(quat_mul(dq, q), dim=-1)
        torch.testing.assert_close(traj["pos"][:, s], p)
        torch.testing.assert_close(traj["quat"][:, s], q)
        torch.testing.assert_close(traj["lin_vel"][:, s], rv)
        torch.testing.assert_close(traj["ang_vel"][:, s], rw)
    torch.testing.assert_close(v, rv)
    torch.testing.assert_close(w, rw)
    assert torch.equal(v[1], v0[1])  # not moving: velocity unchanged


def test_newton_adapter_names_missing_private_members():
    """A Newton without the private solver members the simulator relies on fails at construction,
    in one line naming them and the version the adapter was written against."""
    from types import SimpleNamespace

    from forcegrip_rl.sim import newton_adapter

    solver = SimpleNamespace(_kinematic_weld_body=None, _kinematic_weld_eq=None)
    with pytest.raises(RuntimeError, match="_update_model_inertial_properties, _invalidate_contact_fast_path") as err:
        newton_adapter.check_solver(solver)
    assert newton_adapter.NEWTON_VERSION in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(RuntimeError, match="no weld for root body 7"):
        newton_adapter.root_weld_equality(solver, 7)
