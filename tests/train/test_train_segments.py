"""`atmo-train --from RUN`: a curriculum segment starts from another run's checkpoint, goes on
with its curve and env-steps under a new config, and exports the best of its own evaluations."""

import csv
import json

import torch
import yaml

from atmo_deploy.train import cli
from atmo_deploy.train.runner import _rescore, _start_segment

NUM_ENVS, HORIZON = 32, 8
BATCH = NUM_ENVS * HORIZON
FIRST_END = BATCH * 7  # the overlapped loop's first iteration collects two batches


def _config(tmp_path, name, max_env_steps, **reward):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({
        "env": {"num_envs": NUM_ENVS}, "ppo": {"horizon": HORIZON}, "reward": reward,
        "run": {"max_env_steps": max_env_steps, "eval_interval_steps": 10 * max_env_steps,
                "eval_episodes": 8, "final_eval_episodes": 8, "checkpoint_interval": 2}}))
    return str(path)


def _train(*args):
    return cli.main([*args, "--seed", "3", "--no-progress"])


def _curve(run):
    return [int(row["env_steps"]) for row in csv.DictReader((run / "curve.csv").open())]


def test_a_segment_goes_on_from_the_run_and_selects_among_its_own_evaluations(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    assert _train("--config", _config(tmp_path, "a", FIRST_END), "-o", str(first)) == 0
    assert _curve(first) == [0, FIRST_END]
    # The first segment's best row is kept in its checkpoint; make it unbeatable, so that a
    # segment that still selected over the whole curve would export the first run's network.
    saved = torch.load(first / "checkpoint.pt", weights_only=False)
    saved["state"]["curve"][-1].update(success_rate=1.0, touchdown_tilt_deg_mean=90.0,
                                       touchdown_speed_mean=0.1)
    torch.save(saved, first / "checkpoint.pt")
    before = (first / "checkpoint.pt").read_bytes()

    end = FIRST_END + 4 * BATCH
    assert _train("--config", _config(tmp_path, "b", end, tilt=1.2), "--from", str(first),
                  "-o", str(second)) == 0
    assert (first / "checkpoint.pt").read_bytes() == before  # the source run is untouched
    assert _curve(second) == [0, FIRST_END, end]  # one curve over both segments
    rows = list(csv.DictReader((second / "metrics.csv").open()))
    # (the overlapped loop's first iteration after a restart collects two batches)
    assert [int(r["env_steps"]) for r in rows] == [FIRST_END + BATCH * k for k in (2, 3, 4)]
    meta = json.loads((second / "policy" / "policy.json").read_text())
    assert meta["training"]["selected"]["env_steps"] == end
    assert meta["training"]["config"]["reward"]["tilt"] == 1.2
    assert yaml.safe_load((second / "run.yaml").read_text())["started_from"] == str(first)


def test_from_a_directory_without_a_checkpoint_is_one_clear_line(tmp_path, capsys):
    assert _train("--from", str(tmp_path / "nothing"), "-o", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--from" in err[0] and "checkpoint.pt" in err[0], err


def test_a_resumed_segment_selects_among_its_own_rows_only():
    curve = [{"success_rate": 1.0, "touchdown_tilt_deg_mean": 80.0, "touchdown_speed_mean": 0.3,
              "score": 0.0}]
    state = {"curve": curve, "best_row": 0, "best_score": 1.0}
    _start_segment(state, "runs/first")
    _rescore(state)  # stopped before the segment's first evaluation
    assert state["best_row"] is None and state["best_score"] == -1.0
    curve.append({"success_rate": 0.5, "touchdown_tilt_deg_mean": 60.0,
                  "touchdown_speed_mean": 0.5, "score": 0.0})
    state["best_row"] = None  # a checkpoint of the segment saved before it selected a row
    _rescore(state)
    assert state["best_row"] == 1  # not row 0 of the first run, which scores higher
    assert state["started_from"] == "runs/first"
