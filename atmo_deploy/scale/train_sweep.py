"""``atmo-train sweep``: many training runs (seeds x a configuration grid) as Ray tasks.

    atmo-train sweep --seeds 0-4 --set ppo.learning_rate=1e-3,3e-4 -o runs/lr-sweep
    atmo-train sweep --config base.yaml --seeds 0-1 --address auto -o /shared/runs/sweep
    atmo-train sweep --recipe policies/atmo/recipe.yaml --seeds 0-4 -o runs/recipe-seeds

Each trial is exactly ``atmo-train --config SWEEP/sweep/NAME.yaml --seed S -o SWEEP/NAME``
(the same entry point, run inside a Ray task), so its run directory is the one a local run
writes, and ``atmo-train ... --resume -o SWEEP/NAME`` continues it anywhere. With
``--recipe`` each trial is ``atmo-train recipe RECIPE --seed S -o SWEEP/seed=S`` instead (every
segment of the curriculum, :mod:`atmo_deploy.train.recipe`). One trial reserves
one CPU group (``--cpus-per-trial``, default the trial's MuJoCo and torch thread count) or, with
``--device cuda``, one GPU. A failed trial is reported and the others go on; the finished ones
are then compared with ``atmo-train compare`` (table, ``compare.json`` and ``curves.png``).

Sweep bookkeeping in ``SWEEP/sweep/``: each trial's config overrides (``NAME.yaml``) and its
output (``NAME.log``); ``SWEEP/sweep.json`` records every trial's state. ``--resume`` skips the
finished trials and resumes the others from their checkpoints.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import itertools
import json
import re
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from atmo_deploy.errors import AtmoError
from atmo_deploy.files import write_json_atomically
from atmo_deploy.scale.cluster import LOCAL, TaskOutcome, connect, run_tasks

STATE_FILE = "sweep.json"
BOOK_DIR = "sweep"
COMPARE_FILE = "compare.json"
FIGURE_FILE = "curves.png"
SECTIONS = ("env", "reward", "ppo", "run")


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7"`` and ``"2"`` also work."""
    seeds: list[int] = []
    for part in text.split(","):
        match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not match:
            raise AtmoError(f"--seeds {text!r}: expected FIRST-LAST or a comma list, e.g. 0-4")
        first, last = int(match.group(1)), int(match.group(2) or match.group(1))
        if last < first:
            raise AtmoError(f"--seeds {text!r}: {last} < {first}")
        seeds += range(first, last + 1)
    if len(set(seeds)) != len(seeds):
        raise AtmoError(f"--seeds {text!r}: a seed is listed twice")
    return seeds


def _split_values(text: str) -> list[str]:
    """Comma-separated values; commas inside [...] belong to a list value."""
    values, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "]": -1}.get(char, 0)
        if char == "," and depth == 0:
            values.append(current)
            current = ""
        else:
            current += char
    values.append(current)
    return [v.strip() for v in values]


def parse_value(text: str) -> Any:
    """A YAML scalar or list; numbers such as ``1e-3`` (a string to YAML 1.1) become floats."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise AtmoError(f"--set value {text!r}: not YAML ({error})") from error
    if isinstance(value, str):
        with contextlib.suppress(ValueError):
            return float(value)
    return value


@dataclass(frozen=True)
class GridAxis:
    """One ``--set SECTION.KEY=V1,V2`` axis: the key and its values (as typed, and parsed)."""

    key: str
    texts: tuple[str, ...]
    values: tuple[Any, ...]


def parse_set(text: str) -> GridAxis:
    """Parse ``section.key=v1,v2``; AtmoError for a malformed one."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    section, dot, name = key.partition(".")
    if not sep or not dot or not name or not raw.strip():
        raise AtmoError(f"--set {text!r}: expected SECTION.KEY=V1,V2 (e.g. "
                        "ppo.learning_rate=1e-3,3e-4)")
    if section not in SECTIONS:
        raise AtmoError(f"--set {text!r}: section {section!r} is not one of "
                        f"{', '.join(SECTIONS)}")
    texts = tuple(_split_values(raw))
    if any(not t for t in texts) or len(set(texts)) != len(texts):
        raise AtmoError(f"--set {text!r}: empty or repeated value")
    return GridAxis(key, texts, tuple(parse_value(t) for t in texts))


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep (paths absolute, so any worker finds them).

    Attributes:
        name: directory name inside the sweep, e.g. ``ppo.learning_rate=3e-4__seed=1``.
        seed: training seed.
        setting: the grid values of this trial (key -> value as typed).
        run_dir: its run directory.
        config_path: YAML overrides it trains with (``--config``).
        log_path: its captured output.
        device: cpu or cuda.
        randomization: randomization.yaml, or None for the paper's ranges.
        vehicle: vehicle.yaml, or None for ATMO.
        recipe: a training recipe the trial runs (None: one run of ``config_path``; for a
            recipe trial ``config_path`` is the recipe).
    """

    name: str
    seed: int
    setting: dict[str, str]
    run_dir: str
    config_path: str
    log_path: str
    device: str
    randomization: str | None
    vehicle: str | None
    recipe: str | None = None

    def argv(self) -> list[str]:
        """The ``atmo-train`` arguments of this trial (``--resume`` when it has a checkpoint,
        or for a recipe a recipe state)."""
        from atmo_deploy.train.recipe import STATE_FILE
        from atmo_deploy.train.runner import CHECKPOINT_FILE

        common = ["--seed", str(self.seed), "--device", self.device, "--no-progress",
                  "-o", self.run_dir]
        if self.recipe:
            argv = ["recipe", self.recipe, *common]
            if self.vehicle:
                argv += ["--vehicle", self.vehicle]
            if (Path(self.run_dir) / STATE_FILE).exists():
                argv.append("--resume")
            return argv
        argv = ["--config", self.config_path, *common]
        if self.randomization:
            argv += ["--randomization", self.randomization]
        if self.vehicle:
            argv += ["--vehicle", self.vehicle]
        if (Path(self.run_dir) / CHECKPOINT_FILE).exists():
            argv.append("--resume")
        return argv


class TrialError(Exception):
    """A trial's ``atmo-train`` ended with a non-zero exit code (its last output line)."""


def run_trial(trial: Trial) -> dict[str, Any]:
    """Train one trial (inside a Ray task): ``atmo-train`` with its output in ``log_path``.
    Returns the wall time (s) and the exported bundle's final evaluation."""
    from atmo_deploy.train import cli
    from atmo_deploy.train.report import summarize_run

    started = time.perf_counter()
    with open(trial.log_path, "a") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        print(f"# atmo-train {' '.join(trial.argv())}", flush=True)
        code = cli.main(trial.argv())
    if code != 0:
        lines = [line for line in Path(trial.log_path).read_text().splitlines() if line.strip()]
        raise TrialError(f"exit {code}: {lines[-1] if lines else 'no output'}")
    summary = summarize_run(trial.run_dir)
    return {"wall_s": time.perf_counter() - started, "success_rate": summary.success_rate,
            "train_wall_s": summary.wall_s, "env_steps": summary.env_steps}


def _base_config(path: str | None) -> dict[str, Any]:
    if path is None:
        return {}
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as error:
        raise AtmoError(f"cannot read config {path}: {error}") from error
    if not isinstance(data, dict):
        raise AtmoError(f"{path}: expected a mapping of sections")
    return data


def _absolute(path: str | None) -> str | None:
    if path is None:
        return None
    if not Path(path).exists():
        raise AtmoError(f"{path}: no such file")
    return str(Path(path).resolve())


def plan_trials(args: argparse.Namespace, out: Path) -> tuple[list[Trial], list[dict]]:
    """Every (grid setting, seed) as a :class:`Trial`, and each trial's config overrides
    (validated now: an unknown key or a wrongly typed value stops the sweep before it starts)."""
    from atmo_deploy.train.config import config_from_dict

    if args.recipe:
        return _plan_recipe_trials(args, out)
    axes = [parse_set(text) for text in args.set or []]
    if len({a.key for a in axes}) != len(axes):
        raise AtmoError("each --set key may be given once")
    base = _base_config(args.config)
    trials, configs = [], []
    for combination in itertools.product(*[range(len(a.values)) for a in axes]):
        config = copy.deepcopy(base)
        setting = {}
        for axis, i in zip(axes, combination, strict=True):
            section, name = axis.key.split(".", 1)
            config.setdefault(section, {})[name] = axis.values[i]
            setting[axis.key] = axis.texts[i]
        label = "__".join(f"{key}={text}" for key, text in setting.items())
        config_from_dict(copy.deepcopy(config), f"--set {label or 'base config'}")
        for seed in parse_seeds(args.seeds):
            name = f"{label}__seed={seed}" if label else f"seed={seed}"
            trials.append(Trial(
                name=name, seed=seed, setting=setting, run_dir=str(out / name),
                config_path=str(out / BOOK_DIR / f"{name}.yaml"),
                log_path=str(out / BOOK_DIR / f"{name}.log"), device=args.device,
                randomization=_absolute(args.randomization), vehicle=_absolute(args.vehicle)))
            configs.append(config)
    return trials, configs


def _plan_recipe_trials(args: argparse.Namespace, out: Path) -> tuple[list[Trial], list[dict]]:
    """One trial per seed, each the whole recipe. The config listed for each trial is the
    recipe's segment that keeps the most threads busy (for ``--cpus-per-trial``'s default)."""
    from atmo_deploy.train.config import config_from_dict
    from atmo_deploy.train.recipe import load_recipe

    if args.set or args.config or args.randomization:
        raise AtmoError("--recipe brings its own configs and ranges: it does not combine with "
                        "--set, --config or --randomization")
    recipe = _absolute(args.recipe)
    segments = load_recipe(recipe)
    trials = [Trial(name=f"seed={seed}", seed=seed, setting={}, run_dir=str(out / f"seed={seed}"),
                    config_path=recipe,
                    log_path=str(out / BOOK_DIR / f"seed={seed}.log"), device=args.device,
                    randomization=None, vehicle=_absolute(args.vehicle), recipe=recipe)
              for seed in parse_seeds(args.seeds)]
    busiest = max(segments, key=lambda s: config_from_dict(copy.deepcopy(s.config)).cpu_threads())
    return trials, [busiest.config] * len(trials)


def cpus_per_trial(args: argparse.Namespace, configs: list[dict]) -> float:
    """``--cpus-per-trial``, or the most threads any trial keeps busy
    (:meth:`TrainConfig.cpu_threads`)."""
    if args.cpus_per_trial is not None:
        if args.cpus_per_trial <= 0:
            raise AtmoError("--cpus-per-trial must be positive")
        return args.cpus_per_trial
    from atmo_deploy.train.config import config_from_dict

    parsed = [config_from_dict(copy.deepcopy(c)) for c in configs]
    return float(max(c.cpu_threads() for c in parsed))


def _write_configs(out: Path, trials: list[Trial], configs: list[dict]) -> None:
    (out / BOOK_DIR).mkdir(parents=True, exist_ok=True)
    for trial, config in zip(trials, configs, strict=True):
        if trial.recipe:
            continue  # its config_path is the recipe itself
        Path(trial.config_path).write_text(yaml.safe_dump(config, sort_keys=False))


def _prepare(out: Path, trials: list[Trial], resume: bool) -> dict[str, Any]:
    state_path = out / STATE_FILE
    if state_path.exists() and not resume:
        raise AtmoError(f"{out} already holds a sweep; pass --resume to continue it or choose "
                        "another -o")
    state: dict[str, Any] = {"trials": {}}
    if state_path.exists():
        try:
            state = json.loads(state_path.read_text())
            if not isinstance(state["trials"], dict):
                raise TypeError("trials is not a mapping")
        except (ValueError, KeyError, TypeError) as error:
            raise AtmoError(f"{state_path}: not an atmo-train sweep state") from error
    for trial in trials:
        entry = state["trials"].get(trial.name, {})
        if entry.get("status") != "done":
            state["trials"][trial.name] = {"status": "pending", "seed": trial.seed,
                                           "setting": trial.setting, "run": trial.run_dir}
    return state


def sweep(argv: list[str], compare: Callable[[list[str]], int]) -> int:
    """``atmo-train sweep``; ``compare`` is ``atmo-train compare``'s entry (run dirs + flags).
    Exit 0 when every trial finished, 1 when some failed (they are listed), 2 for bad input."""
    args = build_parser().parse_args(argv)
    out = Path(args.output).resolve()
    trials, configs = plan_trials(args, out)
    cpus = cpus_per_trial(args, configs)
    gpus = 1.0 if args.device == "cuda" else 0.0
    state = _prepare(out, trials, args.resume)
    todo = [t for t in trials if state["trials"][t.name]["status"] != "done"]
    state.update({"address": args.address or LOCAL, "cpus_per_trial": cpus,
                  "gpus_per_trial": gpus})
    with connect(args.address or LOCAL) as cluster:
        cluster.check_fits(cpus, gpus, "one trial")
        _write_configs(out, trials, configs)  # nothing is written before Ray answered
        print(f"sweep: {len(trials)} trials ({len(trials) - len(todo)} already done) on Ray at "
              f"{cluster.address}: {cluster.cpus:g} CPUs, {cluster.gpus:g} GPUs; "
              f"{cpus:g} CPUs{' + 1 GPU' if gpus else ''} per trial", flush=True)
        write_json_atomically(out / STATE_FILE, state)
        with tqdm(total=len(todo), desc="atmo-train sweep", unit="trial", file=sys.stderr,
                  disable=args.no_progress) as bar:
            def done(i: int, outcome: TaskOutcome) -> None:
                trial = todo[i]
                entry = state["trials"][trial.name]
                if outcome.error is None:
                    entry.update(status="done", **outcome.value)
                    tqdm.write(f"trial {trial.name}: done in {outcome.value['wall_s']:.0f} s, "
                               f"success {outcome.value['success_rate']:.3f}")
                else:
                    entry.update(status="failed", error=outcome.error)
                    tqdm.write(f"trial {trial.name}: FAILED: {outcome.error} "
                               f"(log: {trial.log_path})")
                write_json_atomically(out / STATE_FILE, state)
                bar.update(1)

            run_tasks(run_trial, todo, num_cpus=cpus, num_gpus=gpus, on_done=done)
    finished = [t.run_dir for t in trials if state["trials"][t.name]["status"] == "done"]
    failed = [t.name for t in trials if state["trials"][t.name]["status"] == "failed"]
    if finished:
        compare([*finished, "--figure", str(out / FIGURE_FILE)])
        from atmo_deploy.train.report import compare_runs

        (out / COMPARE_FILE).write_text(json.dumps(
            {"trials": [asdict(t) for t in trials], **compare_runs(finished)}, indent=2) + "\n")
    print(f"sweep: {len(finished)} of {len(trials)} trials finished"
          + (f"; failed: {', '.join(failed)}" if failed else "")
          + (f"; compared in {out / COMPARE_FILE} and {out / FIGURE_FILE}" if finished else ""))
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``atmo-train sweep``."""
    parser = argparse.ArgumentParser(
        prog="atmo-train sweep", description="Train seeds x a configuration grid as Ray tasks "
        "(one per CPU group or GPU) and compare them as 'atmo-train compare' does.")
    parser.add_argument("--seeds", default="0", help="seeds: FIRST-LAST or a comma list "
                        "(default 0)")
    parser.add_argument("--set", action="append", metavar="SECTION.KEY=V1,V2",
                        help="a grid axis over a config key, e.g. ppo.learning_rate=1e-3,3e-4; "
                        "repeat for a product grid")
    parser.add_argument("--config", help="YAML overrides every trial starts from")
    parser.add_argument("--recipe", help="a training recipe (atmo-train recipe): each trial "
                        "trains all its segments for one seed")
    parser.add_argument("--randomization", help="randomization.yaml from atmo-sysid "
                        "(default: the paper's ranges)")
    parser.add_argument("--vehicle", help="vehicle.yaml (default: ATMO)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="cuda: one GPU per trial (networks on the GPU, simulation on CPUs)")
    parser.add_argument("--cpus-per-trial", type=float,
                        help="CPUs one trial reserves (default: the threads it keeps busy, "
                        "env.nthread + run.torch_threads with the overlapped update)")
    parser.add_argument("--address", help="join a Ray cluster: auto or HOST:PORT (default: "
                        "start a local instance on 127.0.0.1)")
    parser.add_argument("--resume", action="store_true",
                        help="continue a sweep: skip finished trials, resume the others")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("-o", "--output", required=True, help="sweep directory")
    return parser
