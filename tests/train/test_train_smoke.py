"""Smoke training through the real CLI: about a minute of PPO must clearly beat the untrained
policy, and leave a complete run directory and an evaluable bundle."""

import csv
import json

import torch
import yaml

from atmo_deploy.sysid.randomization import default_randomization, save_randomization
from atmo_deploy.train import cli
from atmo_deploy.train.config import config_from_dict
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import AtmoEnv
from atmo_deploy.train.evaluate import mean_step_reward
from atmo_deploy.train.ppo import DeterministicPolicy, RslVecEnv, build_ppo
from atmo_deploy.vehicle import load_vehicle, save_vehicle

VEHICLE = load_vehicle(None)
RANGES = default_ranges(VEHICLE)
UPDATES = 100
NUM_ENVS, HORIZON = 128, 16
# env-steps: 101 rollouts, since the default overlapped loop's first iteration collects two
# (the first update needs one to train on).
BUDGET = NUM_ENVS * HORIZON * (UPDATES + 1)
HALF_WAY = NUM_ENVS * HORIZON * 51  # the periodic evaluations: here and at the budget's end
SMOKE = {
    "env": {"num_envs": NUM_ENVS},
    "ppo": {"horizon": HORIZON},
    "run": {"max_env_steps": BUDGET, "max_wall_time_s": 150.0,
            "eval_interval_steps": HALF_WAY, "eval_episodes": 64,
            "final_eval_episodes": 64,
            "checkpoint_interval": 20, "torch_threads": 1},
}


def test_smoke_training_learns_and_exports(tmp_path, capsys):
    config = tmp_path / "smoke.yaml"
    config.write_text(yaml.safe_dump(SMOKE))
    randomization = tmp_path / "randomization.yaml"
    save_randomization(default_randomization(VEHICLE), randomization)
    vehicle = tmp_path / "vehicle.yaml"
    save_vehicle(VEHICLE, vehicle)
    run = tmp_path / "run"
    assert cli.main(["--config", str(config), "--seed", "1", "--no-progress", "--randomization",
                     str(randomization), "--vehicle", str(vehicle), "-o", str(run)]) == 0
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert int(rows[-1]["env_steps"]) == BUDGET  # the step budget, not the wall limit, ended it
    assert len(rows) == UPDATES
    # Same task, same seed, deterministic policies: the untrained actor (seed 1) vs the bundle.
    config = config_from_dict(SMOKE)
    env = config.env
    torch.manual_seed(1)
    venv = RslVecEnv(AtmoEnv(VEHICLE, env, config.reward, RANGES, seed=1))
    untrained = DeterministicPolicy(build_ppo(venv, config.ppo).get_policy())
    before = mean_step_reward(untrained, VEHICLE, env, config.reward, RANGES, 150, seed=7)
    after = mean_step_reward(str(run / "policy"), VEHICLE, env, config.reward, RANGES, 150,
                             seed=7)
    # Untrained: about -0.062 per step (it crashes, -2 each time). After the 100 updates: +0.038
    # for seed 1 with the braking default reward (2026-12-24; the reward before it gave +0.018,
    # +0.022 on 256 environments). A seeded run repeats exactly, whatever the load, since the
    # overlapped collector samples from its own generator; before that the threads' timing
    # moved the gain by a third. The test asks for a third of today's gain.
    assert after > before + 0.012, (before, after)
    for name in ("config.yaml", "curve.csv", "checkpoint.pt", "policy/policy.onnx",
                 "policy/policy.pt", "policy/policy.json"):
        assert (run / name).exists(), name
    meta = json.loads((run / "policy" / "policy.json").read_text())
    assert meta["training"]["env_steps"] == BUDGET
    assert meta["randomization"]["source"] == str(randomization)
    assert meta["randomization"]["motor_time_constant"]["low"] == 0.10
    assert meta["evaluation"]["episodes"] == 64
    curve = meta["training"]["curve"]  # the time-to-quality curve travels with the bundle
    # Evaluated on the env-step schedule: at the start, half way and at the end.
    assert [row["env_steps"] for row in curve] == [0, HALF_WAY, BUDGET]
    assert meta["training"]["raw_env_steps_per_s"] > 0  # the machine's baseline travels too
    assert 0.0 < meta["training"]["update_share"] < 1.0
    assert meta["training"]["selected"]["env_steps"] in {row["env_steps"] for row in curve}
    capsys.readouterr()
    assert cli.main(["eval", "--policy", str(run / "policy"), "--episodes", "16", "--json",
                     "--no-push", "--nominal"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("episodes", "success_rate", "touchdown_tilt_deg_mean", "touchdown_speed_mean",
                "final_distance_mean"):
        assert key in summary
    assert summary["episodes"] == 16 and 0.0 <= summary["success_rate"] <= 1.0
    # A second run into the same directory must not clobber it.
    assert cli.main(["--config", str(config), "-o", str(run)]) == 2
