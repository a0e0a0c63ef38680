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
    assert TrainConfig().stages == ()  # the default configuration has no curriculum
    config = config_from_dict({"stages": [
        {"at_update": 100, "reward": {"touchdown_bonus": 20.0}},
        {"at_update": 50, "reward": {"touchdown_tilt_low": math.radians(55.0)}}]})
    assert config.reward_at(0) == config.reward
    assert config.reward_at(49) == config.reward
    at_50 = config.reward_at(50)  # stages apply in update order, whatever the list order
    assert at_50.touchdown_tilt_low == pytest.approx(math.radians(55.0))
    assert at_50.touchdown_bonus == config.reward.touchdown_bonus
    last = config.reward_at(10_000)
    assert last.touchdown_bonus == 20.0
    assert last.touchdown_tilt_low == pytest.approx(math.radians(55.0))  # still in force
    none = config_from_dict({"stages": []})
    assert none.reward_at(10_000) == none.reward
    custom = config_from_dict({"stages": [{"at_update": 5, "reward": {"tilt": 0.8}}]})
    assert custom.reward_at(4).tilt == 0.4 and custom.reward_at(5).tilt == 0.8
    with pytest.raises(AtmoError, match="unknown key 'tilted'"):
        config_from_dict({"stages": [{"at_update": 5, "reward": {"tilted": 0.8}}]})
    with pytest.raises(AtmoError, match="at_update"):
        config_from_dict({"stages": [{"reward": {}}]})


def test_cpu_threads_count_the_overlapped_update_beside_the_collection():
    assert TrainConfig().cpu_threads() == 2  # the default: one MuJoCo, one torch thread, overlapped
    sequential = config_from_dict({"ppo": {"overlap_update": False},
                                   "env": {"nthread": 2}, "run": {"torch_threads": 2}})
    assert sequential.cpu_threads() == 2  # one after the other: the larger of the two
    wide = config_from_dict({"env": {"nthread": 3}, "run": {"torch_threads": 2}})
    assert wide.cpu_threads() == 5
