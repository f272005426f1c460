"""Recipe configuration: files, overrides, validation errors, device defaults (no env needed)."""

import tomllib
from pathlib import Path

import pytest
import torch

from forcegrip_rl.envs import EnvConfig
from forcegrip_rl.recipes.config import (
    DEVICE_DEFAULTS,
    ConfigError,
    RecipeConfig,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    dump_toml,
    load_config,
    resolve_device_defaults,
)
from forcegrip_rl.recipes.ppo import build_parser, main

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def test_defaults():
    cfg = load_config()
    assert cfg.ppo.lr == 3e-4 and cfg.env.num_envs == 0 and cfg.run.epochs == 0  # 0: device default
    assert cfg.env == EnvConfig() and cfg.model.el_off is False


def test_cli_override_types():
    cfg = apply_overrides(
        RecipeConfig(),
        [
            "ppo.lr=1e-4",
            "ppo.num_minibatches=8",
            "ppo.normalize_advantage=false",
            "model.trunk_widths=[512, 256]",
            "run.name=my_run",
            "run.wandb=online",
            "ppo.entropy_coeff=0",
        ],
    )
    assert cfg.ppo.lr == 1e-4 and isinstance(cfg.ppo.lr, float)
    assert cfg.ppo.num_minibatches == 8
    assert cfg.ppo.normalize_advantage is False
    assert cfg.model.trunk_widths == (512, 256)
    assert cfg.run.name == "my_run" and cfg.run.wandb == "online"
    assert cfg.ppo.entropy_coeff == 0.0 and isinstance(cfg.ppo.entropy_coeff, float)


def test_env_overrides_are_typed():
    cfg = apply_overrides(RecipeConfig(), ["env.curriculum=C3", "env.proximity_reward=false", "env.schedule=[10, 5]"])
    assert cfg.env.curriculum == "C3" and cfg.env.proximity_reward is False
    assert cfg.env.schedule == (10, 5)
    nested = apply_overrides(cfg, ["env.sim.hand.drive_kd=0.2", "env.sim={hold_time=1.0}", "env.num_envs=12"])
    assert nested.env.sim.hand.drive_kd == 0.2 and nested.env.sim.hold_time == 1.0 and nested.env.num_envs == 12
    assert nested.env.curriculum == "C3"  # a table sets the keys it names, the rest stay


def test_unknown_key_lists_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) ppo\.learning_rate.*valid ppo keys:.*\blr\b"):
        apply_overrides(RecipeConfig(), ["ppo.learning_rate=1e-3"])
    with pytest.raises(ConfigError, match="valid groups"):
        apply_overrides(RecipeConfig(), ["optim.lr=1e-3"])
    with pytest.raises(ConfigError, match="valid groups"):
        config_from_dict({"trainer": {}})
    with pytest.raises(ConfigError, match="group.key=value"):
        apply_overrides(RecipeConfig(), ["lr=1e-3"])


@pytest.mark.parametrize(
    "override, message",
    [
        ("ppo.lr=fast", "ppo.lr must be a number"),
        ("ppo.lr=-1.0", "ppo.lr"),
        ("ppo.num_minibatches=0", "num_minibatches"),
        ("ppo.num_minibatches=2.5", "must be an integer"),
        ("ppo.normalize_advantage=1", "true or false"),
        ("ppo.lr_schedule=exponential", "one of"),
        ("ppo.gamma=1.5", "gamma"),
        ("run.device=tpu", "run.device"),
        ("run.epochs=-1", "run.epochs"),
        ("run.name='..'", "not . or .."),  # would write the run into its root's parent
        ("run.name='.'", "not . or .."),
        ("run.seed=-1", "run.seed must be in"),
        ("run.seed=4294967296", "run.seed must be in"),
        ("model.activation=gelu", "activation"),
        ("model.trunk_widths=256", "must be a list"),
    ],
)
def test_bad_values_raise(override, message):
    with pytest.raises(ConfigError, match=message):
        apply_overrides(RecipeConfig(), [override])


def test_recipe_file_and_errors(tmp_path):
    good = tmp_path / "r.toml"
    good.write_text('[ppo]\nlr = 1e-3\n[run]\nname = "x"\n')
    cfg = load_config(good, ["ppo.lr=2e-3"])
    assert cfg.ppo.lr == 2e-3 and cfg.run.name == "x"  # CLI wins over the file
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo]\nlr = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    typo = tmp_path / "typo.toml"
    typo.write_text("[run]\nepoch = 3\n")
    with pytest.raises(ConfigError, match="run.epoch"):
        load_config(typo)


@pytest.mark.parametrize(
    "name", ["c1", "c2", "c3", "c4", "c5", "c6", "pr_off", "el_off", "smoke", "c1_480hz", "c1_240hz", "c1_stiff"]
)
def test_shipped_recipes_load(name):
    cfg = load_config(RECIPES / f"{name}.toml")
    assert cfg.run.name == name
    expected = name.upper() if name in ("c1", "c2", "c3", "c4", "c5", "c6") else "C1"  # the others are C1 variants
    assert cfg.env.curriculum == expected
    assert cfg.model.el_off is (name == "el_off")
    assert cfg.env.proximity_reward is (name != "pr_off")
    # the gripping physics: the same 30 Hz decisions of 16, 8 or 4 steps, stiffer drives and friction
    fine = name in ("c1_480hz", "c1_240hz", "c1_stiff")
    assert cfg.env.sim.substeps == {"c1_480hz": 16, "c1_240hz": 8}.get(name, 4)
    assert cfg.env.sim.hand.drive_ke == (10.0 if fine else 3.0)
    assert cfg.env.sim.physics_dt * cfg.env.sim.substeps == pytest.approx(1.0 / 30.0)
    assert cfg.env.sim.impratio == (10.0 if fine else 1.0)


def test_dump_toml_round_trips():
    cfg = apply_overrides(RecipeConfig(), ["env.curriculum=C4", "model.trunk_widths=[64]", "ppo.adam_eps=1e-8"])
    text = dump_toml(cfg)
    tomllib.loads(text)
    assert config_to_dict(config_from_dict(tomllib.loads(text))) == config_to_dict(cfg)


def test_device_defaults():
    cfg = RecipeConfig()
    cpu = resolve_device_defaults(cfg, torch.device("cpu"))
    cuda = resolve_device_defaults(cfg, torch.device("cuda"))
    assert (cpu.env.num_envs, cpu.ppo.rollout_steps) == (
        DEVICE_DEFAULTS["cpu"]["num_envs"],
        DEVICE_DEFAULTS["cpu"]["rollout_steps"],
    )
    assert cpu.env.num_envs <= 16 and cpu.run.epochs <= 50
    assert cuda.env.num_envs >= 1024 and cuda.run.epochs == 2400
    explicit = resolve_device_defaults(
        apply_overrides(cfg, ["env.num_envs=12", "ppo.rollout_steps=2"]), torch.device("cuda")
    )
    assert (explicit.env.num_envs, explicit.ppo.rollout_steps) == (12, 2)
    with pytest.raises(ConfigError, match="divisible"):
        resolve_device_defaults(apply_overrides(cfg, ["env.num_envs=3", "ppo.rollout_steps=3"]), torch.device("cpu"))


def test_ppo_num_envs_is_a_deprecated_alias(capsys):
    """Old recipe files, overrides and saved configs set ppo.num_envs: read as env.num_envs."""
    cfg = config_from_dict({"ppo": {"num_envs": 6, "lr": 1e-3}})
    assert cfg.env.num_envs == 6 and cfg.ppo.lr == 1e-3
    assert "ppo.num_envs is deprecated" in capsys.readouterr().err
    assert apply_overrides(RecipeConfig(), ["ppo.num_envs=5"]).env.num_envs == 5
    assert "ppo.num_envs is deprecated" in capsys.readouterr().err
    saved = config_from_dict({"env": {"curriculum": "C2"}, "ppo": {"num_envs": 7}}, notify_deprecated=False)
    assert saved.env.num_envs == 7 and saved.env.curriculum == "C2"
    assert capsys.readouterr().err == ""
    with pytest.raises(ConfigError, match="set env.num_envs only"):
        config_from_dict({"env": {"num_envs": 4}, "ppo": {"num_envs": 8}})


def test_env_group_checked_against_env_config():
    with pytest.raises(ConfigError, match="valid env keys"):
        apply_overrides(RecipeConfig(), ["env.no_such_option=1"])


@pytest.mark.parametrize(
    "table, message",
    [
        (
            {"env": {"sim": {"hand": {"stiffness": 1.0}}}},
            "unknown key(s) env.sim.hand.stiffness; valid env.sim.hand keys:",
        ),
        ({"env": {"num_envs": "many"}}, "env.num_envs must be an integer, got 'many'"),
        ({"env": {"sim": {"substeps": 2.5}}}, "env.sim.substeps must be an integer, got 2.5"),
        ({"env": {"trigger_levels": [0.5, "x"]}}, "env.trigger_levels"),
        ({"env": {"sim": {"object": {"types": "sphere"}}}}, "env.sim.object.types must be a list"),
        ({"env": {"sim": 3}}, "env.sim must be a table"),
        ({"env": {"num_envs": -1}}, "num_envs must be >= 0"),
        ({"env": {"trigger_levels": [0.5], "trigger_track": [0.5]}}, "exclude each other"),
        ({"model": {"trunk_widths": [64, "x"]}}, "model.trunk_widths[1] must be an integer"),
    ],
)
def test_loader_errors_are_one_line(table, message):
    with pytest.raises(ConfigError) as err:
        config_from_dict(table)
    text = str(err.value)
    assert message in text and "\n" not in text, text


def test_cli_help_lists_flags():
    text = build_parser().format_help()
    for flag in ("--set", "--resume", "--stop-at", "--wandb", "--device", "--print-config"):
        assert flag in text


@pytest.mark.parametrize(
    "override, message",
    [
        ("env.sim={bogus=1}", "unknown key(s) env.sim.bogus"),
        ("env.sim={hold_time=-1.0}", "hold_time >= 0"),
        ("env.schedule=[-1, -1]", "schedule must be two non-negative"),
        ("env.sim={hand={drive_kd='x'}}", "env.sim.hand.drive_kd must be a number"),
        ("env.sim={object={types=['cube']}}", "'cube'"),
        ("env.sim={object=3}", "env.sim.object must be a table"),
        ("env.sim={num_worlds=3}", "unknown key(s) env.sim.num_worlds"),
        ("env.trigger_freq_range=[1.0, 0.5]", "freq_range must satisfy lo <= hi"),
        ("env.flat_frame='left'", "frame must be 'ovr' or 'unity'"),
        ("env.termination_distance=nan", "must be a number, got nan"),
        ("ppo.lr=inf", "ppo.lr must be finite"),
    ],
)
def test_bad_values_fail_at_print_config(override, message, capsys):
    assert main(["--print-config", "--set", override]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and message in err, err
