"""Copy the part of a recipe's output directory that resumes it and compares it into git.

    python policies/atmo-seeds/snapshot.py runs/r1 policies/atmo-seeds/s1

Kept: the recipe state and recipe, every segment's config.yaml and run.yaml, the last finished
segment's curve.csv and bundle (``policy/``, which ``atmo-train compare`` reads), and the
checkpoint that ``atmo-train recipe --resume`` goes on from: the current segment's, or the last
finished segment's when the current one has none yet (with the current segment's curve.csv and
metrics.csv beside it). Dropped: curve.png and every other checkpoint. Stop the training first:
a running recipe rewrites its state at the end of each segment.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from atmo_deploy.policy import RUN_BUNDLE_DIR
from atmo_deploy.train.recipe import RECIPE_COPY, STATE_FILE
from atmo_deploy.train.runner import CHECKPOINT_FILE as CHECKPOINT

KEPT_IN_EVERY_SEGMENT = ("config.yaml", "run.yaml")


def _copy(source: Path, target: Path) -> None:
    if source.is_dir():
        shutil.copytree(source, target, dirs_exist_ok=True)
    elif source.is_file():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)


def snapshot(run: Path, target: Path) -> None:
    """Replace ``target`` with the resumable, comparable part of the recipe output ``run``."""
    state = json.loads((run / STATE_FILE).read_text())
    names = [segment["name"] for segment in state["segments"]]
    done: list[str] = state["done"]
    current = next((name for name in names if name not in done), None)
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for name in (STATE_FILE, RECIPE_COPY):
        _copy(run / name, target / name)
    for name in names:
        for file in KEPT_IN_EVERY_SEGMENT:
            _copy(run / name / file, target / name / file)
    if done:
        _copy(run / done[-1] / "curve.csv", target / done[-1] / "curve.csv")
        _copy(run / done[-1] / RUN_BUNDLE_DIR, target / done[-1] / RUN_BUNDLE_DIR)
    if current is None:
        return
    if (run / current / CHECKPOINT).is_file():
        for file in (CHECKPOINT, "curve.csv", "metrics.csv"):
            _copy(run / current / file, target / current / file)
    elif done:
        _copy(run / done[-1] / CHECKPOINT, target / done[-1] / CHECKPOINT)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.strip().splitlines()[2].strip())
    snapshot(Path(sys.argv[1]), Path(sys.argv[2]))
