"""Training recipes: a curriculum of segments, each a new segment (``atmo-train --from``) of the
one before, run by one command.

    atmo-train recipe policies/atmo/recipe.yaml --seed 1 -o runs/recipe-s1

A recipe file (schema ``atmo-recipe/1``)::

    schema: atmo-recipe/1
    base:                                      # config overrides every segment starts from
      env: {disturbance: paper+bias}
      run: {max_wall_time_s: 200000}           # s, over the whole recipe (default 900)
    segments:
      - config: {run: {max_env_steps: 22020096}}
      - config: {stages: [{at_update: 1344, reward: {tilt: 0.8}}],
                 run: {max_env_steps: 32014336}}
      - randomization: training_randomization.yaml
        config: {run: {max_env_steps: 48005120}}

Each segment's ``config`` is merged onto the one before it (mappings key by key, ``stages``
appended: a curriculum keeps its stages), so a segment names only what changes. Its
``randomization`` (a randomization.yaml, relative to the recipe file) is its own: a segment
without one trains on the paper's ranges. ``run.max_env_steps`` is where a segment ends, counted
over the whole recipe, so it must grow from segment to segment; ``run.max_wall_time_s`` also
counts over the whole recipe (a segment goes on with the wall time of the ones before), so a
recipe names one that fits all its segments, and a segment that the limit stops is an error,
not a finished segment (raise the limit and ``--resume``).

The output directory holds ``segment-1`` ... ``segment-N`` (each an ordinary run directory; the
last one's curve is the whole lineage's and its ``policy/`` the recipe's bundle),
``recipe.yaml`` (the recipe as it was last run) and ``recipe-state.json`` (the seed, the
vehicle, the segments and which of them are finished). ``--resume`` skips the finished segments
and resumes the interrupted one; it needs the same recipe, but for the wall-time limit (a
randomization file counts by its name and contents, so the directory resumes after a move).
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from atmo_deploy.errors import AtmoError
from atmo_deploy.files import write_json_atomically
from atmo_deploy.policy import RUN_BUNDLE_DIR

SCHEMA = "atmo-recipe/1"
STATE_FILE = "recipe-state.json"
"""Inside a recipe's output directory: the seed, the recipe's source and the finished
segments."""
RECIPE_COPY = "recipe.yaml"
"""Inside a recipe's output directory: the recipe file as it was last run."""


@dataclass(frozen=True)
class Segment:
    """One segment of a recipe.

    Attributes:
        name: its run directory's name inside the recipe's output (``segment-K``).
        config: the full config overrides it trains with (base and every segment up to it
            merged), as ``atmo-train --config`` reads them.
        randomization: its randomization.yaml (absolute), or None for the paper's ranges.
        max_env_steps: where it ends (env-steps over the whole recipe).
    """

    name: str
    config: dict[str, Any]
    randomization: str | None
    max_env_steps: int


def merge_overrides(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``update`` merged onto ``base`` (neither is changed): sections key by key, ``stages``
    appended to the stages of ``base``."""
    merged = copy.deepcopy(base)
    for section, values in update.items():
        if section == "stages":
            merged["stages"] = [*merged.get("stages", []), *copy.deepcopy(values)]
        elif isinstance(values, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **copy.deepcopy(values)}
        else:
            merged[section] = copy.deepcopy(values)
    return merged


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise AtmoError(f"{where}: expected a mapping")
    return value


def parse_recipe(data: Any, where: str, root: Path) -> list[Segment]:
    """The segments of a recipe's YAML data (``root``: where relative randomization paths
    start). Every segment's config is validated now, so a typo stops the recipe before its
    first segment trains."""
    from atmo_deploy.sysid.randomization import load_randomization
    from atmo_deploy.train.config import config_from_dict

    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise AtmoError(f"{where}: not a training recipe (expected 'schema: {SCHEMA}')")
    unknown = set(data) - {"schema", "base", "segments", "description"}
    if unknown:
        raise AtmoError(f"{where}: unknown key {sorted(unknown)[0]!r} (schema, description, "
                        "base, segments)")
    entries = data.get("segments")
    if not isinstance(entries, list) or not entries:
        raise AtmoError(f"{where}.segments: expected a non-empty list of {{config, "
                        "randomization}}")
    overrides = _mapping(data.get("base"), f"{where}.base")
    segments: list[Segment] = []
    for k, entry in enumerate(entries, start=1):
        here = f"{where}.segments[{k - 1}]"
        entry = _mapping(entry, here)
        extra = sorted(set(entry) - {"config", "randomization"})
        if extra:
            raise AtmoError(f"{here}: unknown key {extra[0]!r} (config, randomization)")
        overrides = merge_overrides(overrides, _mapping(entry.get("config"), f"{here}.config"))
        config = config_from_dict(copy.deepcopy(overrides), here)
        if segments and config.run.max_env_steps <= segments[-1].max_env_steps:
            raise AtmoError(f"{here}: run.max_env_steps {config.run.max_env_steps} does not "
                            f"go past the segment before ({segments[-1].max_env_steps})")
        randomization = entry.get("randomization")
        if randomization is not None:
            path = root / str(randomization)
            if not path.is_file():
                raise AtmoError(f"{here}.randomization: {path}: no such file")
            randomization = str(path.resolve())
            try:
                load_randomization(randomization)
            except AtmoError as error:
                raise AtmoError(f"{here}.randomization: {error}") from error
        segments.append(Segment(f"segment-{k}", overrides, randomization,
                                config.run.max_env_steps))
    return segments


def load_recipe(path: str | Path) -> list[Segment]:
    """Read a recipe file (AtmoError, one line, for an unreadable or malformed one)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise AtmoError(f"cannot read recipe {path}: {error}") from error
    return parse_recipe(data, str(path), Path(path).resolve().parent)


def _read_state(out: Path) -> dict[str, Any]:
    try:
        state = json.loads((out / STATE_FILE).read_text())
        if not isinstance(state["done"], list) or not isinstance(state["seed"], int) \
                or not isinstance(state["segments"], list):
            raise TypeError("done or segments is not a list, or seed not an integer")
        missing = {"recipe", "vehicle"} - set(state)
        if missing:
            raise KeyError(sorted(missing)[0])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise AtmoError(f"{out / STATE_FILE}: not a recipe state ({error!r})") from error
    return state


def _fingerprint(segments: list[Segment]) -> list[dict[str, Any]]:
    """What a resumed recipe must keep: every segment's config, ranges and end. The wall-time
    limit may change (it counts over the whole recipe, so a resume may need a larger one).
    A randomization file counts by its name and contents, not its absolute path, so a recipe's
    directory resumes in another checkout and refuses a changed file."""
    out = []
    for segment in segments:
        config = copy.deepcopy(segment.config)
        config.get("run", {}).pop("max_wall_time_s", None)
        ranges = None
        if segment.randomization is not None:
            source = Path(segment.randomization)
            ranges = {"file": source.name,
                      "sha256": hashlib.sha256(source.read_bytes()).hexdigest()}
        out.append({"name": segment.name, "config": config, "randomization": ranges,
                    "max_env_steps": segment.max_env_steps})
    return out


def _first_difference(ran: list[dict[str, Any]], now: list[dict[str, Any]]) -> str:
    """Where two fingerprints (:func:`_fingerprint`) part, in words."""
    if len(ran) != len(now):
        return f"it had {len(ran)} segments, this one has {len(now)}"
    for before, after in zip(ran, now, strict=True):
        keys = [key for key in ("config", "randomization", "max_env_steps")
                if before.get(key) != after.get(key)]
        if keys:
            return f"{after['name']}'s {' and '.join(keys)} changed"
    return "its segments changed"


def _open_output(out: Path, recipe: str | Path, segments: list[Segment], seed: int,
                 vehicle_path: str | None, resume: bool) -> dict[str, Any]:
    """The recipe state of ``out``: a new one, or with ``resume`` the one there (which must be
    of the same recipe, seed and vehicle)."""
    fingerprint = _fingerprint(segments)
    if (out / STATE_FILE).exists():
        if not resume:
            raise AtmoError(f"{out} already holds a recipe; pass --resume to continue it or "
                            "choose another -o")
        state = _read_state(out)
        if (state["seed"], state["vehicle"]) != (seed, vehicle_path):
            raise AtmoError(f"{out}: --resume needs the same --seed and --vehicle (it ran "
                            f"with --seed {state['seed']}, vehicle {state['vehicle'] or 'ATMO'})")
        if state["segments"] != fingerprint:
            raise AtmoError(f"{out}: --resume needs the same recipe ({state['recipe']}: "
                            f"{_first_difference(state['segments'], fingerprint)}; only "
                            "run.max_wall_time_s may change)")
    else:
        if any((out / s.name).exists() for s in segments):
            raise AtmoError(f"{out} holds segment directories but no {STATE_FILE}: not a "
                            "recipe's output; choose another -o")
        state = {"recipe": str(recipe), "seed": seed, "vehicle": vehicle_path,
                 "segments": fingerprint, "done": []}
    out.mkdir(parents=True, exist_ok=True)
    (out / RECIPE_COPY).write_text(Path(recipe).read_text())
    write_json_atomically(out / STATE_FILE, state)
    return state


def run_recipe(recipe: str | Path, out_dir: str | Path, seed: int = 0, resume: bool = False,
               vehicle_path: str | None = None, device: str = "cpu",
               progress: bool = True) -> Path:
    """Train every segment of ``recipe`` into ``out_dir`` and return the last segment's
    bundle directory. With ``resume`` an interrupted recipe goes on (same recipe, seed and
    vehicle; finished segments are skipped, the interrupted one resumes from its checkpoint).
    """
    from atmo_deploy.sysid.randomization import load_randomization
    from atmo_deploy.train.config import config_from_dict
    from atmo_deploy.train.domain import default_ranges, ranges_from_randomization
    from atmo_deploy.train.runner import CHECKPOINT_FILE, train
    from atmo_deploy.vehicle import load_vehicle

    segments = load_recipe(recipe)
    vehicle = load_vehicle(vehicle_path)
    out = Path(out_dir)
    state = _open_output(out, recipe, segments, seed, vehicle_path, resume)
    previous: Path | None = None
    for segment in segments:
        run_dir = out / segment.name
        if segment.name in state["done"]:
            previous = run_dir
            continue
        resumed = (run_dir / CHECKPOINT_FILE).exists()
        if previous is not None and not resumed and not (previous / CHECKPOINT_FILE).is_file():
            raise AtmoError(f"{segment.name} starts from {previous}, which has no "
                            f"{CHECKPOINT_FILE} (the recipe's directory lost it)")
        ranges = (default_ranges(vehicle) if segment.randomization is None else
                  ranges_from_randomization(load_randomization(segment.randomization)))
        config = config_from_dict(copy.deepcopy(segment.config), segment.name)
        start = "" if previous is None else f" from {previous.name}"
        print(f"recipe: {segment.name} of {len(segments)}{start}"
              f"{' (resumed)' if resumed else ''}, to {segment.max_env_steps / 1e6:.1f} M "
              f"env-steps, {segment.randomization or 'paper ranges'}", flush=True)
        result = train(config, vehicle, ranges, run_dir, seed=seed,
                       randomization_source=segment.randomization, progress=progress,
                       device=device, start_from=previous)
        if result.env_steps < segment.max_env_steps:
            raise AtmoError(
                f"{segment.name} stopped at {result.env_steps / 1e6:.1f} M of "
                f"{segment.max_env_steps / 1e6:.1f} M env-steps: run.max_wall_time_s "
                f"({config.run.max_wall_time_s:g} s) counts over the whole recipe; raise it in "
                "the recipe and run again with --resume")
        state["done"].append(segment.name)
        write_json_atomically(out / STATE_FILE, state)
        previous = run_dir
    return out / segments[-1].name / RUN_BUNDLE_DIR


def recipe_run_dir(path: str | Path) -> Path:
    """The run directory that stands for ``path``: itself, or for a recipe's output directory
    its last finished segment (whose curve is the whole lineage's)."""
    out = Path(path)
    if not (out / STATE_FILE).exists():
        return out
    done = _read_state(out)["done"]
    if not done:
        raise AtmoError(f"{out}: a recipe with no finished segment yet")
    return out / done[-1]
