"""The training config: YAML overrides, validation and the reward stages."""

import math

import pytest
import yaml

from atmo_deploy.errors import AtmoError
from atmo_deploy.train.config import TrainConfig, config_from_dict, load_config


def test_defaults_round_trip_through_yaml(tmp_path):
    config = TrainConfig()
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config.to_dict()))
    assert load_config(path) == config


def test_overrides_and_their_validation():
    config = config_from_dict({"env": {"num_envs": 64}, "ppo": {"actor_hidden": [64, 64]}})
    assert config.env.num_envs == 64 and config.ppo.actor_hidden == (64, 64)
    with pytest.raises(AtmoError, match="unknown key 'num_env'"):
        config_from_dict({"env": {"num_env": 64}})
    with pytest.raises(AtmoError, match="unknown section 'rewards'"):
        config_from_dict({"rewards": {}})
    with pytest.raises(AtmoError, match="expected a number"):
        config_from_dict({"reward": {"tilt": "big"}})
    with pytest.raises(AtmoError, match="expected true/false"):
        config_from_dict({"env": {"push": 1}})


def test_reward_stages_accumulate_by_update():
    config = TrainConfig()
    assert config.reward_at(0) == config.reward
    assert config.reward_at(749).distance_linear == 0.0
    at_800 = config.reward_at(800)
    assert at_800.distance_linear == -0.5
    assert at_800.touchdown_tilt_low == config.reward.touchdown_tilt_low
    at_1100 = config.reward_at(1100)
    assert at_1100.distance_linear == -0.5  # still in force
    assert at_1100.touchdown_tilt_low == pytest.approx(math.radians(55.0))
    at_1500 = config.reward_at(1500)
    assert at_1500.touchdown_bonus == 10.0
    assert at_1500.touchdown_tilt_low == pytest.approx(math.radians(60.0))
    last = config.reward_at(10_000)
    assert last.touchdown_bonus == 16.0
    assert last.touchdown_tilt_high == pytest.approx(math.radians(77.0))
    assert last.touchdown_tilt_low == pytest.approx(math.radians(55.0))  # from the stage before
    assert (last.touchdown_speed_good, last.touchdown_speed_bad) == (0.55, 1.0)
    assert config.reward_at(2699).touchdown_speed_bad == 0.9
    none = config_from_dict({"stages": []})
    assert none.reward_at(10_000) == none.reward
    custom = config_from_dict({"stages": [{"at_update": 5, "reward": {"tilt": 0.8}}]})
    assert custom.reward_at(4).tilt == 0.4 and custom.reward_at(5).tilt == 0.8
    with pytest.raises(AtmoError, match="unknown key 'tilted'"):
        config_from_dict({"stages": [{"at_update": 5, "reward": {"tilted": 0.8}}]})
    with pytest.raises(AtmoError, match="at_update"):
        config_from_dict({"stages": [{"reward": {}}]})
