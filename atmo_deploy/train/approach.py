"""The touchdown approach of a policy: mean tilt, descent speed and base height against the
time before the first wheel contact, split by each episode's thrust coefficient.

``atmo-train approach`` prints and plots it. It shows *how* a policy reaches its touchdown
tilt: a policy that brakes and then tilts at the full rate through the last few hundred
milliseconds lands past the critical tilt, while one that holds the tilt where the thrust just
carries the weight lands at that angle (docs/training.md, "The touchdown approach").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from atmo_deploy.train.domain import DomainRanges
from atmo_deploy.train.env import Step
from atmo_deploy.train.evaluate import EvalSpec, evaluate
from atmo_deploy.vehicle import Vehicle

#: Bands [low, high) of the episode's mean thrust coefficient over the nominal one: the
#: weak-motor, nominal and strong-motor episodes.
THRUST_BANDS = ((0.0, 0.9), (0.9, 1.1), (1.1, np.inf))
#: Times before the first wheel contact that ``atmo-train approach`` prints (s).
TABLE_TIMES_S = (1.0, 0.5, 0.3, 0.2, 0.1, 0.0)


@dataclass(frozen=True)
class ApproachBand:
    """The mean approach of the episodes in one thrust band.

    Attributes:
        label: e.g. ``"c_T < 0.9 x nominal"``.
        episodes: episodes with a first wheel contact after the whole window.
        tilt_deg: (W + 1,) mean tilt (deg) at each time of ``ApproachProfile.time_before_s``.
        descent_speed: (W + 1,) mean downward vertical speed (m/s, ENU -z).
        height_m: (W + 1,) mean base height (m, ENU z).
    """

    label: str
    episodes: int
    tilt_deg: np.ndarray
    descent_speed: np.ndarray
    height_m: np.ndarray


@dataclass(frozen=True)
class ApproachProfile:
    """One policy's approach: ``time_before_s`` (W + 1,) runs from the window (s) down to 0,
    the control step of the first wheel contact; one band per :data:`THRUST_BANDS`."""

    policy: str
    time_before_s: np.ndarray
    bands: tuple[ApproachBand, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: lists of floats, NaN as None (an empty band)."""
        def values(array: np.ndarray) -> list[float | None]:
            return [None if not np.isfinite(v) else round(float(v), 4) for v in array]

        return {"policy": self.policy, "time_before_s": values(self.time_before_s),
                "bands": [{"label": b.label, "episodes": b.episodes,
                           "tilt_deg": values(b.tilt_deg),
                           "descent_speed": values(b.descent_speed),
                           "height_m": values(b.height_m)} for b in self.bands]}


class _Recorder:
    """Collects tilt, descent speed and height of every step, rows of (n,)."""

    def __init__(self) -> None:
        self.tilt: list[np.ndarray] = []
        self.descent: list[np.ndarray] = []
        self.height: list[np.ndarray] = []

    def __call__(self, step: Step) -> None:
        self.tilt.append(np.degrees(step.tilt_rad))
        self.descent.append(-step.vertical_velocity)
        self.height.append(step.height_m)


def _band_label(low: float, high: float) -> str:
    if low <= 0.0:
        return f"c_T < {high:g} x nominal"
    if not np.isfinite(high):
        return f"c_T >= {low:g} x nominal"
    return f"c_T {low:g}-{high:g} x nominal"


def _band_mean(track: np.ndarray, rows: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """Mean over the ``chosen`` episodes (columns of ``track``, (T, n)) at their ``rows``
    ((W + 1, k) step indices); NaN for an empty band."""
    if chosen.size == 0:
        return np.full(rows.shape[0], np.nan)
    return track[rows, chosen[None, :]].mean(axis=1)


def approach_profile(policy: Any, vehicle: Vehicle, spec: EvalSpec, ranges: DomainRanges,
                     window_s: float = 1.5, name: str | None = None) -> ApproachProfile:
    """Fly ``spec``'s deterministic episodes and average each thrust band's approach over the
    ``window_s`` (s) before the first wheel contact. Episodes without a contact, or whose
    contact comes before the window is full, are left out (``ApproachBand.episodes`` counts
    the rest). The value at 0 s is the step of the contact: its tilt is the touchdown tilt."""
    recorder = _Recorder()
    result = evaluate(policy, vehicle, spec, ranges=ranges, on_step=recorder)
    period = vehicle.simulation.control_period
    window = round(window_s / period)
    outcome = result.outcome  # the touchdowns the evaluation counts (none after an early end)
    # the recorder's row of the contact step: time_s at its end is (row + 1) control periods
    first = np.where(outcome.touched_down,
                     np.rint(np.nan_to_num(outcome.touchdown_time_s) / period) - 1, -1
                     ).astype(int)
    usable = outcome.touched_down & (first >= window)
    ratio = (result.episodes.domain.thrust_coefficient.mean(axis=1)
             / float(np.mean(vehicle.effective_thrust_coefficient)))
    offsets = np.arange(window, -1, -1)
    tilt, descent, height = (np.array(track) for track in
                             (recorder.tilt, recorder.descent, recorder.height))
    bands = []
    for low, high in THRUST_BANDS:
        chosen = np.flatnonzero(usable & (ratio >= low) & (ratio < high))
        rows = first[chosen][None, :] - offsets[:, None]  # (W + 1, k)
        bands.append(ApproachBand(label=_band_label(low, high), episodes=int(chosen.size),
                                  tilt_deg=_band_mean(tilt, rows, chosen),
                                  descent_speed=_band_mean(descent, rows, chosen),
                                  height_m=_band_mean(height, rows, chosen)))
    return ApproachProfile(policy=name or str(policy), time_before_s=offsets * period,
                           bands=tuple(bands))


def plot_approach(profiles: list[ApproachProfile], path: str | Path) -> Path:
    """A PNG: rows tilt (deg), descent speed (m/s) and base height (m), columns the thrust
    bands, one line per policy, against the time before the first wheel contact (s)."""
    rows = (("tilt_deg", "tilt (deg)"), ("descent_speed", "descent speed (m/s, down)"),
            ("height_m", "base height (m)"))
    columns = len(THRUST_BANDS)
    fig, grid = plt.subplots(len(rows), columns, figsize=(4.6 * columns, 8.4), squeeze=False,
                             sharex=True)
    for column in range(columns):
        for row, (field, label) in enumerate(rows):
            ax = grid[row][column]
            for profile in profiles:
                band = profile.bands[column]
                ax.plot(-profile.time_before_s, getattr(band, field),
                        label=f"{profile.policy} (n={band.episodes})")
            ax.set(ylabel=label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(profiles[0].bands[column].label)
                ax.legend(fontsize=7)
            if row == len(rows) - 1:
                ax.set_xlabel("time to the first wheel contact (s)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def approach_table(profile: ApproachProfile) -> list[str]:
    """Printable lines: per band, tilt / descent speed / height at :data:`TABLE_TIMES_S`
    (those inside the window)."""
    times = [t for t in TABLE_TIMES_S if t <= profile.time_before_s[0] + 1e-9]
    steps = [int(np.argmin(np.abs(profile.time_before_s - t))) for t in times]
    header = "".join(f"{f'-{t:.1f} s' if t else 'contact':>18s}" for t in times)
    lines = [profile.policy, " " * 32 + header]
    for band in profile.bands:
        cells = "".join(f"{band.tilt_deg[i]:5.1f}/{band.descent_speed[i]:.2f}/"
                        f"{band.height_m[i]:.2f}".rjust(18) for i in steps)
        lines.append(f"  {band.label:21s} n={band.episodes:4d}" + cells)
    lines.append("  (tilt deg / descent speed m/s down / base height m)")
    return lines
