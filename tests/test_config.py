"""Config validation messages, YAML round trip, overrides, field documentation."""

import dataclasses
import math

import pytest

from agilepe.config import ConfigError, dump_yaml, field_docs, from_dict, load_yaml, override
from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig


@pytest.mark.parametrize(
    "data,needle",
    [
        ({"control_dt": -0.1}, "control_dt = -0.1 is out of range: must be in [0.0001, 1]"),
        ({"substeps": 0}, "substeps = 0 is out of range: must be in [1, 1000]"),
        ({"substeps": 2.5}, "substeps must be an integer"),
        (
            {"actuator": {"thrust_delay": 2}},
            "actuator.thrust_delay = 2.0 is out of range: must be in [0, 0.5]",
        ),
        (
            {"randomization": {"rate_gain_error": "big"}},
            "randomization.rate_gain_error must be a number",
        ),
        ({"roll_rate_max": 0.0}, "roll_rate_max = 0.0 is out of range: must be in (0, 31.4159]"),
        (
            {"pitch_rate_max": 40.0},
            "pitch_rate_max = 40.0 is out of range: must be in (0, 31.4159]",
        ),
        ({"yaw_rate_max": -1.0}, "yaw_rate_max = -1.0 is out of range: must be in (0, 31.4159]"),
        ({"yaw_rate_max": [1, 2]}, "yaw_rate_max must be a number"),
        ({"rate_max": [1, 2, 3]}, "unknown field rate_max"),
        ({"thrust_max": 0.0}, "thrust_max = 0.0 is out of range: must be in (0, 200]"),
        ({"thrust_min": 30.0}, "thrust_min = 30.0 must be below thrust_max"),
        (
            {"randomization": {"drag_range": [0.5, 0.1]}},
            "randomization.drag_range = (0.5, 0.1) must satisfy low <= high",
        ),
        ({"actuator": {"enabled": "yes"}}, "actuator.enabled must be true or false"),
        ({"gravty": 9.8}, "unknown field gravty"),
        ({"actuator": {"delay": 1}}, "unknown field actuator.delay"),
        ({"control_dt": float("nan")}, "control_dt = nan is out of range"),
    ],
)
def test_bad_values_name_field_and_range(data, needle):
    with pytest.raises(ConfigError) as e:
        from_dict(SimConfig, data)
    assert needle in str(e.value)


def test_direct_construction_is_validated_too():
    with pytest.raises(ConfigError, match="smoothing = -1.0 is out of range"):
        ActuatorConfig(smoothing=-1.0)


def test_yaml_round_trip_and_partial_files(tmp_path):
    cfg = SimConfig(substeps=20, actuator=ActuatorConfig(rate_delay=0.02))
    dump_yaml(cfg, tmp_path / "full.yaml")
    assert load_yaml(SimConfig, tmp_path / "full.yaml") == cfg
    (tmp_path / "part.yaml").write_text("actuator:\n  thrust_delay: 0.05\n")
    part = load_yaml(SimConfig, tmp_path / "part.yaml")
    assert part.actuator.thrust_delay == 0.05 and part.substeps == 10
    (tmp_path / "bad.yaml").write_text("actuator: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(SimConfig, tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="not found"):
        load_yaml(SimConfig, tmp_path / "missing.yaml")


def test_overrides():
    cfg = override(SimConfig(), ["actuator.smoothing=0.01", "yaw_rate_max=2", "roll_rate_max=1"])
    assert cfg.actuator.smoothing == 0.01 and cfg.rate_max == (1.0, math.pi, 2.0)
    with pytest.raises(ConfigError, match="unknown field actuator.nope"):
        override(SimConfig(), ["actuator.nope=1"])
    with pytest.raises(ConfigError, match="substeps = -3 is out of range"):
        override(SimConfig(), ["substeps=-3"])


def test_configs_are_hashable_and_frozen():
    cfg = SimConfig()
    hash(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.substeps = 3


@pytest.mark.parametrize("cls", [SimConfig, ActuatorConfig, RandomizationConfig])
def test_every_field_has_a_docstring(cls):
    docs = field_docs(cls)
    missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not missing


def test_command_limits_keep_their_defaults_and_name_their_px4_parameter():
    cfg = SimConfig()
    assert (cfg.thrust_min, cfg.thrust_max) == (0.0, 2.5 * 9.81)
    assert cfg.rate_max == (math.pi, math.pi, math.pi)
    docs = field_docs(SimConfig)
    for name, param in (
        ("roll_rate_max", "MC_ROLLRATE_MAX"),
        ("pitch_rate_max", "MC_PITCHRATE_MAX"),
        ("yaw_rate_max", "MC_YAWRATE_MAX"),
        ("thrust_max", "MPC_THR_HOVER"),
    ):
        assert param in docs[name], name


def test_a_config_stored_before_the_heading_frame_loads_in_world_axes():
    """A complete env mapping written before `obs_frame` existed (a checkpoint's) is the
    world-frame one it was trained with; a partial one (a user's file) takes the default."""
    from agilepe.config import to_dict
    from agilepe.env.config import EnvConfig

    old = to_dict(EnvConfig())
    del old["obs_frame"], old["own_attitude"]
    assert from_dict(EnvConfig, old).obs_frame == "world"
    assert from_dict(EnvConfig, {"arena": [8.0, 8.0, 3.0]}).obs_frame == "heading"
    assert from_dict(EnvConfig, to_dict(EnvConfig())).obs_frame == "heading"
