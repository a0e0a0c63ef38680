"""The time-to-quality figure of a run: deterministic success and touchdown tilt against wall
time, from ``curve.csv`` (one or more runs, e.g. several seeds)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def read_curve(path: str | Path) -> list[dict[str, float]]:
    """Rows of a ``curve.csv`` with numeric values (empty cells become NaN)."""
    with Path(path).open() as f:
        return [{k: float(v) if v not in ("", "None") else float("nan") for k, v in row.items()}
                for row in csv.DictReader(f)]


def plot_curves(curves: dict[str, list[dict[str, float]]], path: str | Path) -> Path:
    """Write a PNG with success rate (left axis) and mean touchdown tilt (right axis) against
    wall time (min), one line pair per named curve, the quality bar dashed."""
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, rows in curves.items():
        minutes = [r["wall_s"] / 60.0 for r in rows]
        ax_s.plot(minutes, [r["success_rate"] for r in rows], marker="o", ms=3, label=name)
        ax_t.plot(minutes, [r["touchdown_tilt_deg_mean"] for r in rows], marker="o", ms=3,
                  label=name)
    ax_s.axhline(0.95, ls="--", c="k", lw=0.8)
    ax_t.axhline(65.0, ls="--", c="k", lw=0.8)
    ax_s.set(xlabel="training wall time (min)", ylabel="deterministic success rate",
             ylim=(0, 1.02), title="success (randomised, pushes)")
    ax_t.set(xlabel="training wall time (min)", ylabel="mean touchdown tilt (deg)",
             ylim=(0, 90), title="touchdown tilt")
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
