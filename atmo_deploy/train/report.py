"""Reading runs back: the time-to-quality figure (deterministic success and touchdown tilt
against wall time and against env-steps, from ``curve.csv``) and the comparison of several
runs (e.g. seeds) that ``atmo-train compare`` prints."""

from __future__ import annotations

import csv
import json
import math
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from atmo_deploy.errors import AtmoError
from atmo_deploy.files import write_json_atomically
from atmo_deploy.policy import METADATA_FILE, RUN_BUNDLE_DIR

QUALITY_BAR = {"success_rate": 0.95, "touchdown_tilt_deg_mean": 65.0, "touchdown_speed_mean": 0.6}


def quality_score(summary: dict[str, Any]) -> float:
    """One number to pick the best policy: the worst of success / 0.95, tilt / 65 deg and
    0.6 m/s / speed (the quality bar; >= 1 meets all three, larger is more margin)."""
    tilt = summary["touchdown_tilt_deg_mean"] or 0.0
    speed = summary["touchdown_speed_mean"] or 10.0
    bar = QUALITY_BAR
    return min(summary["success_rate"] / bar["success_rate"],
               tilt / bar["touchdown_tilt_deg_mean"],
               bar["touchdown_speed_mean"] / max(speed, 1e-6))


CURVE_FILE = "curve.csv"
"""A run's time-to-quality curve, inside the run directory."""
BUNDLE_DIR = RUN_BUNDLE_DIR
"""The exported bundle, inside the run directory."""
BUNDLE_METADATA = Path(BUNDLE_DIR) / METADATA_FILE


def read_curve(path: str | Path) -> list[dict[str, float]]:
    """Rows of a ``curve.csv`` with numeric values (empty cells become NaN)."""
    try:
        with Path(path).open() as f:
            return [{k: float(v) if v not in ("", "None") else float("nan")
                     for k, v in row.items()} for row in csv.DictReader(f)]
    except (OSError, ValueError) as error:
        raise AtmoError(f"cannot read the training curve {path}: {error}") from error


PANELS = (  # (curve column, axis label, y limits, title)
    ("success_rate", "deterministic success rate", (0.0, 1.02), "success (randomised, pushes)"),
    ("touchdown_tilt_deg_mean", "mean touchdown tilt (deg)", (0.0, 90.0), "touchdown tilt"),
    ("touchdown_speed_mean", "mean touchdown vertical speed (m/s)", (0.0, 2.0),
     "touchdown speed"),
)


X_AXES = (  # (curve column, scale, axis label): the top row is wall time, the bottom env-steps
    ("wall_s", 1.0 / 60.0, "training wall time (min)"),
    ("env_steps", 1e-6, "environment steps (M; machine-independent)"),
)


def plot_curves(curves: dict[str, list[dict[str, float]]], path: str | Path) -> Path:
    """Write a PNG with success rate, mean touchdown tilt (deg) and mean touchdown vertical speed
    (m/s) against wall time (min, top row) and against environment steps (M, bottom row), one
    line per named curve and panel, the quality bar dashed."""
    fig, grid = plt.subplots(len(X_AXES), len(PANELS), figsize=(14, 7.2), squeeze=False)
    for axes, (x_column, x_scale, x_label) in zip(grid, X_AXES, strict=True):
        for ax, (column, label, limits, title) in zip(axes, PANELS, strict=True):
            for name, rows in curves.items():
                ax.plot([r[x_column] * x_scale for r in rows], [r[column] for r in rows],
                        marker="o", ms=3, label=name)
            ax.axhline(QUALITY_BAR[column], ls="--", c="k", lw=0.8)
            ax.set(xlabel=x_label, ylabel=label, ylim=limits, title=title)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


@dataclass(frozen=True)
class RunSummary:
    """One training run as ``atmo-train compare`` reports it.

    Attributes:
        run: the run directory.
        seed: training seed.
        wall_s: training wall time of the whole run (s).
        env_steps: environment steps of the whole run.
        minutes_to_bar: wall time (min) of the first periodic evaluation that met the quality
            bar (None: never).
        env_steps_to_bar: environment steps (M) at that evaluation (None: never).
        success_rate: success of the exported policy in its final evaluation (0..1).
        touchdown_tilt_deg_mean: its mean touchdown tilt (deg).
        touchdown_speed_mean: its mean touchdown vertical speed (m/s).
        episodes: episodes of that final evaluation.
        raw_env_steps_per_s: the machine's raw-stepping baseline during the run (env-steps/s,
            :mod:`atmo_deploy.train.throughput`; None for runs that did not measure it).
        update_share: the PPO update's share of collection plus update wall time (0..1; None
            when not recorded).
    """

    run: str
    seed: int
    wall_s: float
    env_steps: int
    minutes_to_bar: float | None
    env_steps_to_bar: float | None
    success_rate: float
    touchdown_tilt_deg_mean: float
    touchdown_speed_mean: float
    episodes: int
    raw_env_steps_per_s: float | None = None
    update_share: float | None = None


def summarize_run(run_dir: str | Path) -> RunSummary:
    """Read ``curve.csv`` and the exported bundle's ``policy.json`` of one run directory (of a
    recipe's output directory: its last finished segment, :func:`recipe_run_dir`)."""
    from atmo_deploy.train.recipe import recipe_run_dir

    run = recipe_run_dir(run_dir)
    meta_path = run / BUNDLE_METADATA
    if not (run / CURVE_FILE).exists() or not meta_path.exists():
        raise AtmoError(f"{run}: not a finished atmo-train run (needs {CURVE_FILE} and "
                        f"{BUNDLE_METADATA})")
    curve = read_curve(run / CURVE_FILE)
    try:
        meta = json.loads(meta_path.read_text())
        training, evaluation = meta["training"], meta["evaluation"]
        met = [row for row in curve if row["score"] >= 1.0]
        return RunSummary(
            run=str(run), seed=int(training["seed"]), wall_s=float(training["wall_time_s"]),
            env_steps=int(training["env_steps"]),
            minutes_to_bar=met[0]["wall_s"] / 60.0 if met else None,
            env_steps_to_bar=met[0]["env_steps"] / 1e6 if met else None,
            raw_env_steps_per_s=training.get("raw_env_steps_per_s"),
            update_share=training.get("update_share"),
            success_rate=float(evaluation["success_rate"]),
            touchdown_tilt_deg_mean=float(evaluation["touchdown_tilt_deg_mean"] or 0.0),
            touchdown_speed_mean=float(evaluation["touchdown_speed_mean"] or float("nan")),
            episodes=int(evaluation["episodes"]))
    except (ValueError, KeyError, TypeError) as error:
        raise AtmoError(f"{meta_path}: not a training bundle's metadata ({error})") from error


def spread(runs: list[RunSummary]) -> dict[str, dict[str, float | None]]:
    """Median, min and max over runs of success, touchdown tilt, touchdown speed, the update's
    share of the wall time, and minutes and env-steps (M) to the bar.

    For the two to-the-bar figures a run that never met the bar counts as later than every
    run that did: the median is over all runs (None when it falls on such a run, i.e. half
    or more never met the bar) and min/max are over the runs that met it; ``met`` counts them.
    """
    out: dict[str, dict[str, float | None]] = {}
    for key in ("success_rate", "touchdown_tilt_deg_mean", "touchdown_speed_mean",
                "minutes_to_bar", "env_steps_to_bar", "update_share"):
        values = [getattr(r, key) for r in runs if getattr(r, key) is not None]
        if not values:
            continue
        if key.endswith("_to_bar"):
            median = statistics.median(values + [math.inf] * (len(runs) - len(values)))
        else:
            median = statistics.median(values)
        out[key] = {"median": None if math.isinf(median) else median, "min": min(values),
                    "max": max(values)}
    out["met"] = {"runs": len(runs), "met_bar": sum(r.minutes_to_bar is not None for r in runs)}
    return out


def compare_runs(run_dirs: list[str | Path], figure: str | Path | None = None
                 ) -> dict[str, Any]:
    """Summaries of ``run_dirs``, their spread and (with ``figure``) one time-to-quality PNG
    with a line per run."""
    runs = [summarize_run(d) for d in run_dirs]
    if figure is not None:
        distinct_seeds = len({r.seed for r in runs}) == len(runs)
        labels = [f"seed {r.seed}" if distinct_seeds else f"{Path(r.run).name} (seed {r.seed})"
                  for r in runs]
        plot_curves({label: read_curve(Path(r.run) / CURVE_FILE)
                     for label, r in zip(labels, runs, strict=True)}, figure)
    return {"runs": [asdict(r) for r in runs], "spread": spread(runs)}


def record_comparison(bundle_dir: str | Path, comparison: dict[str, Any]) -> Path:
    """Write ``comparison`` (from :func:`compare_runs`) into the bundle's ``policy.json`` as
    ``training.seed_spread``, so a shipped policy carries the spread of its configuration.
    The file is replaced atomically."""
    path = Path(bundle_dir) / METADATA_FILE
    try:
        meta = json.loads(path.read_text())
        meta["training"]["seed_spread"] = comparison
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise AtmoError(f"{path}: not a training bundle's metadata ({error})") from error
    write_json_atomically(path, meta)
    return path
