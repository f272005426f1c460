"""Networks: shapes, parameter counts, EL-off switch, normalizer (no env needed)."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from forcegrip_rl.models import (
    ACTION_DIM,
    LocalVoxelEncoder,
    ModelConfig,
    RunningMeanStd,
    format_parameter_counts,
    make_agent,
    parameter_counts,
)

SMALL = ModelConfig(
    hand_widths=(32, 16),
    object_widths=(32, 16),
    task_widths=(16,),
    gvs_channels=(4, 8),
    gvs_features=16,
    lvs_grid_features=4,
    lvs_features=16,
    trunk_widths=(32, 32),
)


def fake_obs(*batch: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs = TensorDict(
        hand=torch.randn(*batch, 186, generator=g),
        object=torch.randn(*batch, 141, generator=g),
        gvs=torch.rand(*batch, 9, 5, 10, generator=g),
        lvs=torch.rand(*batch, 2160, generator=g),
        task=torch.randn(*batch, 86, generator=g),
        batch_size=batch,
    )
    return TensorDict(obs=obs, batch_size=batch)


@pytest.mark.parametrize("batch", [(5,), (3, 4)])
def test_policy_and_value_shapes(batch):
    agent = make_agent(SMALL)
    td = agent.policy(fake_obs(*batch))
    assert td["action"].shape == (*batch, ACTION_DIM)
    assert td["action"].abs().max() <= 1.0
    assert td["action_log_prob"].shape == batch
    assert td["loc"].shape == td["scale"].shape == (*batch, ACTION_DIM)
    assert td["obs_norm", "hand"].shape == (*batch, 186)
    agent.value(td)
    assert td["state_value"].shape == (*batch, 1)


def test_deterministic_action_is_tanh_of_mean():
    agent = make_agent(SMALL)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1 = agent.policy(fake_obs(6))
        a2 = agent.policy(fake_obs(6))
    torch.testing.assert_close(a1["action"], a2["action"])
    torch.testing.assert_close(a1["action"], a1["loc"].tanh())


def test_stored_log_prob_is_the_one_the_loss_recomputes_even_where_tanh_saturates():
    """Collection stores ``action_log_prob``; ClipPPOLoss recomputes it from the stored action
    (``dist.log_prob(action)``). With a wide scale many draws pass tanh's float32 clamp
    (|pre-tanh| > 7.25); the two must still agree, or the PPO ratio is off at zero parameter change."""
    agent = make_agent(ModelConfig(**{**SMALL.__dict__, "init_log_std": 1.5}))
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        td = agent.policy(fake_obs(256))
        saturated = (td["action"].abs() > 1 - 1e-5).float().mean()
        recomputed = agent.actor.get_dist(td).log_prob(td["action"])
    assert saturated > 0.01  # the case in question occurs
    torch.testing.assert_close(recomputed, td["action_log_prob"], rtol=1e-5, atol=1e-4)


def test_default_parameter_counts():
    agent = make_agent()
    counts = parameter_counts(agent)
    assert counts["total"] == sum(p.numel() for p in agent.parameters())
    assert counts["actor"] == sum(v for k, v in counts.items() if k.startswith("actor/"))
    assert counts["critic"] == sum(v for k, v in counts.items() if k.startswith("critic/"))
    # Same encoder design, separate weights: every encoder has the same size in both networks.
    for part in ("hand", "object", "gvs", "lvs", "task", "trunk"):
        assert counts[f"actor/{part}"] == counts[f"critic/{part}"] > 0
    assert counts["actor/head"] == 256 * ACTION_DIM + ACTION_DIM
    assert counts["critic/head"] == 256 + 1
    assert counts["actor/log_std"] == ACTION_DIM
    assert counts["actor/hand"] == 186 * 256 + 256 + 256 * 128 + 128
    assert "total" in format_parameter_counts(counts)


def test_actor_and_critic_share_no_parameters():
    agent = make_agent(SMALL)
    actor = {id(p) for p in agent.actor.parameters()}
    critic = {id(p) for p in agent.critic.parameters()}
    assert actor and critic and not actor & critic


def test_el_off_removes_low_dim_encoders_but_keeps_voxel_encoders():
    on = make_agent(SMALL)
    off = make_agent(ModelConfig(**{**SMALL.__dict__, "el_off": True}))
    c_on, c_off = parameter_counts(on), parameter_counts(off)
    for role in ("actor", "critic"):
        for part in ("hand", "object", "task"):
            assert c_on[f"{role}/{part}"] > 0 and c_off[f"{role}/{part}"] == 0
        for part in ("gvs", "lvs"):
            assert c_on[f"{role}/{part}"] == c_off[f"{role}/{part}"] > 0
    trunk_in = off.actor.module[0].module.trunk[0].in_features
    assert trunk_in == 186 + 141 + 86 + SMALL.gvs_features + SMALL.lvs_features
    assert on.actor.module[0].module.trunk[0].in_features == 16 + 16 + 16 + SMALL.gvs_features + SMALL.lvs_features
    assert off.policy(fake_obs(2))["action"].shape == (2, ACTION_DIM)


def test_local_voxel_encoder_is_per_grid():
    enc = LocalVoxelEncoder([(2, 2, 2), (3, 1, 1)], grid_features=4, out_features=5, activation=torch.nn.ELU)
    assert enc.in_features == 11 and len(enc.grids) == 2
    assert enc.grids[0][0].in_features == 8 and enc.grids[1][0].in_features == 3
    assert enc(torch.rand(7, 11)).shape == (7, 5)
    spec_total = make_agent(SMALL).actor.module[0].module.encoder.lvs.in_features
    assert spec_total == 2160


def test_running_mean_std_matches_batch_statistics():
    x = torch.randn(1000, 3, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1]) + torch.tensor([2.0, -1.0, 0.0])
    rms = RunningMeanStd(3)
    for chunk in x.split(137):
        rms.update(chunk)
    torch.testing.assert_close(rms.mean, x.mean(0))
    torch.testing.assert_close(rms.var, x.var(0, unbiased=False))
    assert (rms.count == 1000).all()


def test_a_feature_constant_so_far_restarts_its_statistics_when_it_first_varies():
    """A wrist-rigid link's velocity is 0 while the curriculum holds the wrist still; once the wrist
    moves its scale comes from the samples that vary, not pooled with the constant ones before."""
    g = torch.Generator().manual_seed(0)
    rms = RunningMeanStd(2)
    for _ in range(50):
        x = torch.randn(200, 2, dtype=torch.float64, generator=g)
        x[:, 1] = 0.0  # never varied yet
        rms.update(x)
    assert rms.std()[1] == 1.0  # only centred: a value off the constant is not blown up to the clip
    assert rms.normalize(torch.tensor([[0.0, 0.17]], dtype=torch.float64), clip=5.0)[0, 1] == pytest.approx(0.17)
    moving = torch.randn(200, 2, dtype=torch.float64, generator=g) * torch.tensor([1.0, 0.1])
    rms.update(moving)
    torch.testing.assert_close(rms.std()[1], moving[:, 1].std(unbiased=False), rtol=1e-3, atol=0.0)
    assert rms.count[1] == 200 and rms.count[0] == 51 * 200  # the varying feature keeps its history
    rms.update(moving)
    assert rms.count[1] == 400  # restarted once


def test_normalizer_loads_statistics_saved_with_one_count_for_all_features():
    """Checkpoints written before the per-feature counts (the shipped policy's) still load."""
    rms = RunningMeanStd(3)
    old = {"mean": torch.ones(3, dtype=torch.float64), "var": torch.full((3,), 4.0, dtype=torch.float64)}
    rms.load_state_dict({**old, "count": torch.tensor(7.0, dtype=torch.float64)})
    assert rms.count.shape == (3,) and (rms.count == 7.0).all()
    torch.testing.assert_close(rms.std(), torch.full((3,), 2.0, dtype=torch.float64), rtol=1e-6, atol=0.0)


def test_normalizer_state_travels_in_state_dict():
    a, b = make_agent(SMALL), make_agent(SMALL)
    obs = fake_obs(64)
    a.normalizer.update(obs)
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.normalizer.stats["hand"].mean, a.normalizer.stats["hand"].mean)
    normed = a.normalizer(obs.clone())["obs_norm", "hand"]
    assert normed.mean(0).abs().max() < 1e-4
    assert normed.abs().max() <= SMALL.obs_clip


def test_bad_model_config_raises():
    with pytest.raises(ValueError, match="activation"):
        ModelConfig(activation="gelu")
    with pytest.raises(ValueError, match="trunk_widths"):
        ModelConfig(trunk_widths=())


def test_gvs_bf16_runs_the_convolutions_in_bfloat16_and_keeps_float32_elsewhere():
    from forcegrip_rl.models import GlobalVoxelEncoder

    torch.manual_seed(0)
    fp32 = GlobalVoxelEncoder((9, 5, 10), (4, 8), 16, torch.nn.ELU)
    bf16 = GlobalVoxelEncoder((9, 5, 10), (4, 8), 16, torch.nn.ELU, bf16=True)
    bf16.load_state_dict(fp32.state_dict())
    grid = torch.rand(6, 9, 5, 10)
    seen = []
    bf16.conv[0].register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    a, b = fp32(grid), bf16(grid)
    assert seen == [torch.bfloat16] and b.dtype == torch.float32
    assert not torch.equal(a, b) and torch.allclose(a, b, atol=0.05, rtol=0.05)  # bf16 rounding, same function
    b.sum().backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in bf16.parameters())


def test_gvs_channels_last_is_a_layout_not_another_function():
    """The channels-last global-voxel CNN keeps its weights and activations channels-last and
    computes the default layout's function with the default layout's state dict (checkpoints pass
    between the two)."""
    from forcegrip_rl.deploy import FlatPolicy
    from forcegrip_rl.models import GlobalVoxelEncoder

    torch.manual_seed(0)
    dense = GlobalVoxelEncoder((9, 5, 10), (4, 8), 16, torch.nn.ELU)
    last = GlobalVoxelEncoder((9, 5, 10), (4, 8), 16, torch.nn.ELU, channels_last=True)
    last.load_state_dict(dense.state_dict())
    cl = torch.channels_last_3d
    assert last.conv[0].weight.is_contiguous(memory_format=cl) and not last.conv[2].weight.is_contiguous()
    seen = []
    last.conv[2].register_forward_hook(lambda m, i, o: seen.append(o.is_contiguous(memory_format=cl)))
    grid = torch.rand(6, 9, 5, 10)
    a, b = dense(grid), last(grid)
    assert seen == [True]
    torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
    b.sum().backward()
    a.sum().backward()
    for (name, p), q in zip(last.named_parameters(), dense.parameters()):
        torch.testing.assert_close(p.grad, q.grad, atol=1e-4, rtol=1e-4, msg=name)
    agent = make_agent(ModelConfig(**{**SMALL.__dict__, "gvs_channels_last": True}))
    assert agent.critic.module.encoder.gvs.conv[0].weight.is_contiguous(memory_format=cl)
    plain = make_agent(SMALL)
    plain.load_state_dict(agent.state_dict())
    flat = FlatPolicy(agent)  # the export's copy is in the default layout (ONNX has no memory formats)
    assert flat.net.encoder.gvs.conv[2].weight.is_contiguous()
    assert agent.policy_net.encoder.gvs.conv[2].weight.is_contiguous(memory_format=cl)


def test_gvs_im2col_computes_the_convolutions_function_and_gradients():
    """The im2col global-voxel CNN (patches times weight, channels-last) gives the cuDNN/Conv3d layout's
    output and every gradient (the grid's too: its patch backward) from the same state dict, for odd and
    even grid sizes and stride 2; the exported copy is the plain network."""
    from forcegrip_rl.deploy import FlatPolicy
    from forcegrip_rl.models import GlobalVoxelEncoder

    torch.manual_seed(0)
    for shape, channels in (((9, 5, 10), (4, 8)), ((4, 7, 6), (3, 5, 6))):
        dense = GlobalVoxelEncoder(shape, channels, 16, torch.nn.ELU)
        gemm = GlobalVoxelEncoder(shape, channels, 16, torch.nn.ELU, im2col=True)
        gemm.load_state_dict(dense.state_dict())
        grid = torch.rand(2, 3, *shape)
        g1, g2 = grid.clone().requires_grad_(), grid.clone().requires_grad_()
        a, b = dense(g1), gemm(g2)
        assert b.shape == a.shape == (2, 3, 16)
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
        weights = torch.randn_like(a)  # an uneven upstream gradient
        (a * weights).sum().backward()
        (b * weights).sum().backward()
        torch.testing.assert_close(g2.grad, g1.grad, atol=1e-5, rtol=1e-4)
        for (name, p), q in zip(gemm.named_parameters(), dense.parameters()):
            torch.testing.assert_close(p.grad, q.grad, atol=1e-4, rtol=1e-4, msg=name)
    with pytest.raises(ValueError, match="exclude each other"):
        ModelConfig(gvs_im2col=True, gvs_channels_last=True)
    agent = make_agent(ModelConfig(**{**SMALL.__dict__, "gvs_im2col": True}))
    assert agent.policy_net.encoder.gvs.im2col and not FlatPolicy(agent).net.encoder.gvs.im2col


def test_gvs_bf16_is_a_model_setting_and_the_export_is_float32():
    from forcegrip_rl.deploy import FlatPolicy

    agent = make_agent(ModelConfig(**{**SMALL.__dict__, "gvs_bf16": True}))
    assert agent.policy_net.encoder.gvs.bf16 and agent.critic.module.encoder.gvs.bf16
    flat = FlatPolicy(agent)
    assert not flat.net.encoder.gvs.bf16 and agent.policy_net.encoder.gvs.bf16  # the copy, not the agent


def test_gvs_mlp_encoder_reads_the_grid_with_fewer_weights():
    """``gvs_encoder = "mlp"``: the grid goes through an MLP in actor and critic (and the exported copy),
    the action depends on every part of the grid, it has fewer weights than the CNN at the default sizes,
    a recipe override selects it, and the CNN's levers with it are an error."""
    from forcegrip_rl.deploy import FlatPolicy
    from forcegrip_rl.models import GlobalVoxelEncoder, GlobalVoxelMLPEncoder
    from forcegrip_rl.recipes.config import load_config

    torch.manual_seed(0)
    agent = make_agent(ModelConfig(**{**SMALL.__dict__, "gvs_encoder": "mlp", "gvs_mlp_hidden": (24,)}))
    assert isinstance(agent.policy_net.encoder.gvs, GlobalVoxelMLPEncoder)
    assert isinstance(agent.critic.module.encoder.gvs, GlobalVoxelMLPEncoder)
    assert isinstance(FlatPolicy(agent).net.encoder.gvs, GlobalVoxelMLPEncoder)
    torch.nn.init.normal_(agent.policy_net.head.weight, std=0.3)
    td = fake_obs(5)
    gvs = td["obs", "gvs"].clone().requires_grad_()
    td["obs", "gvs"] = gvs
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        agent.policy(td)["action"].sum().backward()
    assert gvs.grad.shape == (5, 9, 5, 10)
    assert (gvs.grad.abs().sum(0) > 0).float().mean() > 0.99  # nearly every cell moves the action

    def gvs_weights(cfg: ModelConfig) -> int:
        return sum(p.numel() for p in make_agent(cfg).policy_net.encoder.gvs.parameters())

    assert isinstance(make_agent(ModelConfig()).policy_net.encoder.gvs, GlobalVoxelEncoder)
    assert gvs_weights(ModelConfig(gvs_encoder="mlp")) < 0.6 * gvs_weights(ModelConfig())
    cfg = load_config(None, ["model.gvs_encoder='mlp'", "model.gvs_mlp_hidden=[64, 32]"]).model
    assert cfg.gvs_encoder == "mlp" and tuple(cfg.gvs_mlp_hidden) == (64, 32)
    with pytest.raises(ValueError, match="levers of gvs_encoder"):
        ModelConfig(gvs_encoder="mlp", gvs_bf16=True)
    with pytest.raises(ValueError, match="'conv' or 'mlp'"):
        ModelConfig(gvs_encoder="pointnet")
