"""`atmo-train sweep` on the session's Ray instance: real CLI, real PPO, 20 updates a trial.

Two trials train (seeds 0 and 1); two more ask for a negative learning rate, which torch's Adam
refuses inside the trial: they must be reported while the others finish, and the finished ones
compared as `atmo-train compare` does.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest
import yaml

from atmo_deploy.errors import AtmoError
from atmo_deploy.scale.train_sweep import parse_seeds, parse_set
from atmo_deploy.train.config import config_from_dict

UPDATES = 20
TINY = {
    "env": {"num_envs": 32, "nthread": 1},
    "ppo": {"horizon": 8, "num_epochs": 1, "num_minibatches": 1, "actor_hidden": [32, 32],
            "critic_hidden": [32, 32]},
    # One rollout more than updates: the default overlapped loop's first update needs one.
    "run": {"max_env_steps": 32 * 8 * (UPDATES + 1), "max_wall_time_s": 300.0,
            "eval_interval_s": 1000.0, "eval_episodes": 8, "final_eval_episodes": 8,
            "checkpoint_interval": 10, "torch_threads": 1},
}
LOCAL_RUN_FILES = {"config.yaml", "run.yaml", "metrics.csv", "curve.csv", "curve.png",
                   "checkpoint.pt", "policy/policy.onnx", "policy/policy.pt",
                   "policy/policy.json"}


def _sweep(*args: str) -> subprocess.CompletedProcess:
    # As from a fresh shell: the session's driver set RAY_AUTH_MODE for itself; the CLI must
    # find the cluster's token on its own.
    environment = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_MODE"}
    return subprocess.run([sys.executable, "-m", "atmo_deploy.train.cli", "sweep", *args],
                          capture_output=True, text=True, timeout=600, env=environment)


def test_sweep_trains_trials_on_ray_reports_a_failure_and_compares(ray_address, tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    out = tmp_path / "sweep"
    args = ["--config", str(config), "--seeds", "0-1", "--set", "ppo.learning_rate=1e-3,-1",
            "--cpus-per-trial", "1", "--address", ray_address, "--no-progress", "-o", str(out)]
    result = _sweep(*args)
    assert result.returncode == 1, result.stdout + result.stderr  # some trials failed
    state = json.loads((out / "sweep.json").read_text())["trials"]
    good = ["ppo.learning_rate=1e-3__seed=0", "ppo.learning_rate=1e-3__seed=1"]
    bad = ["ppo.learning_rate=-1__seed=0", "ppo.learning_rate=-1__seed=1"]
    assert [state[name]["status"] for name in good + bad] == ["done"] * 2 + ["failed"] * 2
    for name in bad:
        assert "Invalid learning rate: -1" in state[name]["error"]
        assert f"trial {name}: FAILED: ValueError: Invalid learning rate: -1" in result.stdout
    for seed, name in enumerate(good):
        run = out / name
        # The run directory a local `atmo-train --config ... --seed S -o DIR` writes.
        files = {str(p.relative_to(run)) for p in run.rglob("*") if p.is_file()}
        assert files == LOCAL_RUN_FILES
        assert len(list(csv.DictReader((run / "metrics.csv").open()))) == UPDATES
        expected = config_from_dict({**TINY, "ppo": {**TINY["ppo"], "learning_rate": 1e-3}})
        assert yaml.safe_load((run / "config.yaml").read_text()) == expected.to_dict()
        assert yaml.safe_load((run / "run.yaml").read_text())["seed"] == seed
    comparison = json.loads((out / "compare.json").read_text())
    assert [r["seed"] for r in comparison["runs"]] == [0, 1]
    assert comparison["spread"]["met"]["runs"] == 2
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert "2 of 4 trials finished" in result.stdout
    # Without --resume the sweep directory is protected; with it, finished trials are skipped.
    assert _sweep(*args).returncode == 2
    again = _sweep(*args[:4], "--set", "ppo.learning_rate=1e-3", *args[6:], "--resume")
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 trials (2 already done)" in again.stdout
    assert json.loads((out / "sweep.json").read_text())["trials"][good[0]]["status"] == "done"


def test_grid_and_seed_parsing():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("1,3") == [1, 3]
    axis = parse_set("ppo.actor_hidden=[64,64],[128,128]")
    assert axis.values == ([64, 64], [128, 128])
    assert parse_set("ppo.learning_rate=1e-3,3e-4").values == (1e-3, 3e-4)
    for bad in ("lr=1", "ppo.learning_rate=", "model.width=3", "ppo.clip=0.1,0.1"):
        with pytest.raises(AtmoError):
            parse_set(bad)
    with pytest.raises(AtmoError):
        parse_seeds("4-1")


def test_unknown_config_key_stops_the_sweep_before_it_starts(tmp_path):
    result = _sweep("--set", "ppo.learnin_rate=1e-3", "-o", str(tmp_path / "s"))
    assert result.returncode == 2
    assert "unknown key 'learnin_rate'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()
