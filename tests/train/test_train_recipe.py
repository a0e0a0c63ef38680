"""`atmo-train recipe`: a curriculum of segments run by one command, each a new segment
(`--from`) of the one before; the shipped policy's recipe is the configs it was trained with."""

import copy
import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from atmo_deploy.errors import AtmoError
from atmo_deploy.scale.train_sweep import build_parser, plan_trials
from atmo_deploy.train import cli
from atmo_deploy.train.config import config_from_dict
from atmo_deploy.train.recipe import STATE_FILE, load_recipe, merge_overrides, parse_recipe
from atmo_deploy.train.report import compare_runs

BUNDLE = Path(__file__).resolve().parents[2] / "policies" / "atmo"
NUM_ENVS, HORIZON = 32, 8
BATCH = NUM_ENVS * HORIZON
FIRST_END = BATCH * 7  # the overlapped loop's first iteration collects two batches


def test_segments_merge_key_by_key_and_stages_accumulate():
    base = {"env": {"disturbance": "paper+bias", "num_envs": 64},
            "stages": [{"at_update": 10, "reward": {"tilt": 0.8}}]}
    update = {"env": {"num_envs": 32}, "ppo": {"desired_kl": 0.005},
              "stages": [{"at_update": 20, "reward": {"tilt": 1.2}}]}
    assert merge_overrides(base, update) == {
        "env": {"disturbance": "paper+bias", "num_envs": 32}, "ppo": {"desired_kl": 0.005},
        "stages": [{"at_update": 10, "reward": {"tilt": 0.8}},
                   {"at_update": 20, "reward": {"tilt": 1.2}}]}
    assert base["env"]["num_envs"] == 64 and len(base["stages"]) == 1  # not changed


def test_the_shipped_recipe_is_the_configs_the_shipped_policy_was_trained_with():
    segments = load_recipe(BUNDLE / "recipe.yaml")
    assert [s.max_env_steps for s in segments] == [
        22020096, 32014336, 40009728, 48005120, 54001664, 62000000, 68000000]
    wide = str((BUNDLE / "training_randomization.yaml").resolve())
    assert [s.randomization for s in segments] == [None, None, None, wide, None, None, wide]
    last = config_from_dict(copy.deepcopy(segments[-1].config)).to_dict()
    shipped = yaml.safe_load((BUNDLE / "train_config.yaml").read_text())
    # the recipe's wall-time limit is the only difference (never reached: 171.7 min)
    assert last["run"].pop("max_wall_time_s") >= shipped["run"].pop("max_wall_time_s")
    assert last == shipped
    meta = json.loads((BUNDLE / "policy.json").read_text())
    # (a run stops at the first PPO update at or past its max_env_steps)
    assert 0 <= meta["training"]["env_steps"] - segments[-1].max_env_steps < 16384


@pytest.mark.parametrize(("data", "message"), [
    ({"segments": [{}]}, "schema: atmo-recipe/1"),
    ({"schema": "atmo-recipe/1", "segments": []}, "non-empty list"),
    ({"schema": "atmo-recipe/1", "segments": [{"confg": {}}]}, "unknown key 'confg'"),
    ({"schema": "atmo-recipe/1", "segments": [{"config": {"ppo": {"learnin_rate": 1}}}]},
     "segments[0].ppo: unknown key 'learnin_rate'"),
    ({"schema": "atmo-recipe/1", "segments": [{"config": {"run": {"max_env_steps": 9}}},
                                              {"config": {"reward": {"tilt": 1.0}}}]},
     "does not go past the segment before (9)"),
    ({"schema": "atmo-recipe/1", "segments": [{"randomization": "missing.yaml"}]},
     "no such file"),
    ({"schema": "atmo-recipe/1", "segments": [{"randomization": "bad.yaml"}]},
     "segments[0].randomization"),
])
def test_a_malformed_recipe_names_its_problem(tmp_path, data, message):
    (tmp_path / "bad.yaml").write_text("schema: atmo-randomization/1\nparameters: 3\n")
    with pytest.raises(AtmoError) as error:
        parse_recipe(data, "r.yaml", tmp_path)
    assert message in str(error.value)


def _recipe(tmp_path: Path, max_wall_time_s: float = 3600.0) -> Path:
    shutil.copy(BUNDLE / "training_randomization.yaml", tmp_path / "wide.yaml")
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump({
        "schema": "atmo-recipe/1",
        "base": {"env": {"num_envs": NUM_ENVS}, "ppo": {"horizon": HORIZON},
                 "run": {"eval_interval_steps": 10**9, "eval_episodes": 8,
                         "final_eval_episodes": 8, "checkpoint_interval": 2,
                         "max_wall_time_s": max_wall_time_s}},
        "segments": [
            {"config": {"run": {"max_env_steps": FIRST_END}}},
            {"randomization": "wide.yaml",
             "config": {"stages": [{"at_update": 7, "reward": {"tilt": 1.2}}],
                        "run": {"max_env_steps": FIRST_END + 4 * BATCH}}}]}))
    return path


def _curve(run: Path) -> list[int]:
    return [int(row["env_steps"]) for row in csv.DictReader((run / "curve.csv").open())]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_recipe_trains_its_segments_in_turn_and_resumes_where_it_stopped(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["recipe", str(tmp_path / "recipe.yaml"), "--seed", "3", "--no-progress",
            "-o", str(out)]
    # the wall-time limit counts over the whole recipe: a segment it stops is an error, not
    # a finished segment, and a larger limit may be given on --resume
    _recipe(tmp_path, max_wall_time_s=0.0)
    assert cli.main(args) == 2
    assert "run.max_wall_time_s" in _one_line(capsys)
    assert json.loads((out / STATE_FILE).read_text())["done"] == []
    assert cli.main(args) == 2  # an existing recipe needs --resume
    assert "--resume" in _one_line(capsys)
    _recipe(tmp_path)
    assert cli.main([*args, "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "segment-1 of 2 (resumed)" in printed
    assert "segment-2 of 2 from segment-1" in printed and "wide.yaml" in printed
    second = out / "segment-2"
    assert f"policy bundle: {second / 'policy'}" in printed
    end = FIRST_END + 4 * BATCH
    assert _curve(out / "segment-1") == [0, FIRST_END]  # the stop at 0 is evaluated once
    assert _curve(second) == [0, FIRST_END, end]  # one curve over the lineage
    run = yaml.safe_load((second / "run.yaml").read_text())
    assert run["started_from"] == str(out / "segment-1")
    assert run["randomization"] == str((tmp_path / "wide.yaml").resolve())
    meta = json.loads((second / "policy" / "policy.json").read_text())
    assert meta["training"]["config"]["stages"] == [{"at_update": 7, "reward": {"tilt": 1.2}}]
    assert meta["randomization"]["motor_time_constant"]["high"] == 0.25
    state = json.loads((out / STATE_FILE).read_text())
    assert state["done"] == ["segment-1", "segment-2"]
    # compare reads a recipe's directory as its last finished segment
    assert compare_runs([out])["runs"][0]["run"] == str(second)

    # the directory resumes from another place (a randomization file counts by its name and
    # contents, not its path) and refuses a changed file, naming the segment
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("recipe.yaml", "wide.yaml"):
        shutil.copy(tmp_path / name, moved / name)
    shutil.copytree(out, moved / "out")
    moved_args = ["recipe", str(moved / "recipe.yaml"), "--seed", "3", "--no-progress",
                  "--resume", "-o", str(moved / "out")]
    assert cli.main(moved_args) == 0
    assert capsys.readouterr().err == ""
    (moved / "wide.yaml").write_text((moved / "wide.yaml").read_text() + "\n# edited\n")
    assert cli.main(moved_args) == 2
    assert "segment-2's randomization changed" in _one_line(capsys)

    assert cli.main([*args, "--resume", "--seed", "4"]) == 2  # another seed is another recipe
    assert "--seed 3" in _one_line(capsys)
    # a segment that finished training but was not recorded (killed while exporting) is
    # exported again, not evaluated twice
    _write = json.dumps({**state, "done": ["segment-1"]})
    (out / STATE_FILE).write_text(_write)
    assert cli.main([*args, "--resume"]) == 0
    assert _curve(second) == [0, FIRST_END, end]
    assert json.loads((out / STATE_FILE).read_text())["done"] == ["segment-1", "segment-2"]
    # a segment whose start is gone is one line, not a run from scratch
    (out / STATE_FILE).write_text(_write)
    shutil.rmtree(second)
    (out / "segment-1" / "checkpoint.pt").unlink()
    assert cli.main([*args, "--resume"]) == 2
    assert "no checkpoint.pt" in _one_line(capsys)
    assert not second.exists()


def test_a_sweep_over_a_recipe_runs_it_once_per_seed(tmp_path):
    recipe = _recipe(tmp_path)
    args = build_parser().parse_args(["--recipe", str(recipe), "--seeds", "1-2",
                                      "-o", str(tmp_path / "sweep")])
    trials, configs = plan_trials(args, tmp_path / "sweep")
    assert [t.name for t in trials] == ["seed=1", "seed=2"] and len(configs) == 2
    argv = ["recipe", str(recipe.resolve()), "--seed", "2", "--device", "cpu", "--no-progress",
            "-o", str(tmp_path / "sweep" / "seed=2")]
    assert trials[1].argv() == argv
    (tmp_path / "sweep" / "seed=2").mkdir(parents=True)
    (tmp_path / "sweep" / "seed=2" / STATE_FILE).write_text("{}")
    assert trials[1].argv() == [*argv, "--resume"]  # a started recipe goes on
    mixed = build_parser().parse_args(["--recipe", str(recipe), "--set", "ppo.clip=0.1,0.2",
                                       "-o", str(tmp_path / "s")])
    with pytest.raises(AtmoError, match="does not combine"):
        plan_trials(mixed, tmp_path / "s")


def _snapshot(run: Path, target: Path) -> set[str]:
    script = BUNDLE.parent / "atmo-seeds" / "snapshot.py"
    subprocess.run([sys.executable, str(script), str(run), str(target)], check=True)
    return {str(p.relative_to(target)) for p in target.rglob("*") if p.is_file()}


def test_a_snapshot_of_a_recipe_resumes_and_compares_from_another_place(tmp_path, capsys):
    """policies/atmo-seeds/snapshot.py keeps what a seed needs between sessions: the state,
    the checkpoint it goes on from, and the last finished segment's curve and bundle."""
    args = ["recipe", str(tmp_path / "recipe.yaml"), "--seed", "3", "--no-progress"]
    _recipe(tmp_path, max_wall_time_s=0.0)
    assert cli.main([*args, "-o", str(tmp_path / "out")]) == 2  # stopped in segment-1
    capsys.readouterr()
    kept = _snapshot(tmp_path / "out", tmp_path / "snap")
    assert kept == {"recipe-state.json", "recipe.yaml", "segment-1/config.yaml",
                    "segment-1/run.yaml", "segment-1/checkpoint.pt", "segment-1/curve.csv",
                    "segment-1/metrics.csv"}
    _recipe(tmp_path)
    assert cli.main([*args, "--resume", "-o", str(tmp_path / "snap")]) == 0
    assert "segment-1 of 2 (resumed)" in capsys.readouterr().out
    kept = _snapshot(tmp_path / "snap", tmp_path / "done")
    assert not [name for name in kept if name.endswith(("checkpoint.pt", "curve.png"))]
    assert {"segment-2/curve.csv", "segment-2/policy/policy.json",
            "segment-1/config.yaml"} <= kept
    summary = compare_runs([tmp_path / "done"])["runs"][0]
    assert summary["run"] == str(tmp_path / "done" / "segment-2")
    assert summary["env_steps"] == FIRST_END + 4 * BATCH
    assert cli.main([*args, "--resume", "-o", str(tmp_path / "done")]) == 0  # nothing to train
    assert "segment-2 of 2" not in capsys.readouterr().out
