"""The landing report of one flight: what ``atmo-deploy fly`` prints and writes with --report.

Success follows :mod:`atmo_deploy.landing` (wheels down within 0.4 m of the goal, slower than
1 m/s, no failsafe before the touchdown), judged on the vehicle's own estimate.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from atmo_deploy.errors import AtmoError


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


@dataclass
class LoopStats:
    """Per-tick measurements of the control loop.

    Attributes:
        tick_ms: state received -> command sent (wall ms).
        inference_us: controller ``act`` time (wall µs).
        state_age_ms: age of the state used when the command left (vehicle ms).
        skipped_ticks: ticks not run because a newer estimate in the same poll started a
            later one (the loop had fallen behind).
    """

    tick_ms: list[float] = field(default_factory=list)
    inference_us: list[float] = field(default_factory=list)
    state_age_ms: list[float] = field(default_factory=list)
    skipped_ticks: int = 0

    def add(self, tick_ms: float, inference_us: float, state_age_ms: float) -> None:
        """Record one tick."""
        self.tick_ms.append(tick_ms)
        self.inference_us.append(inference_us)
        self.state_age_ms.append(state_age_ms)


@dataclass
class FlightReport:
    """The outcome of one flight (JSON keys are the attribute names).

    Attributes:
        success: wheels touched down within 0.4 m of the goal slower than 1 m/s, with no
            failsafe before the touchdown.
        touchdown_tilt_deg: arm tilt at the first wheel contact (deg).
        touchdown_speed: downward vertical speed at the sample before contact (m/s).
        distance_to_goal: horizontal distance from the goal at touchdown (m).
        offboard_s: vehicle time under the controller (s).
        offboard_start_s: vehicle time of the switch to OFFBOARD (s since the vehicle started).
        failsafe: None, or the cause of the failsafe.
        failsafe_latency_ms: vehicle time from the last good ODOMETRY to the failsafe command
            when the cause was a stale estimate (ms).
        tick_ms_p50, tick_ms_p99: state received -> command sent (wall ms).
        inference_us_p50, inference_us_p99: controller time per tick (wall µs).
        state_age_ms_p50: age of the state used (vehicle ms).
        ticks: control ticks run.
        skipped_ticks: ticks skipped because a newer estimate that starts a later tick was
            already waiting (the loop fell behind: a CPU stall, a burst of traffic); each is
            a lost sample.
        controller: controller name.
        dry_run: True when nothing was armed.
        landed_by: "controller", "failsafe" or None (did not land / dry run).
        final_distance_to_goal: horizontal distance from the goal at the end (m).
        log: flight log path.
        speed_factor: vehicle seconds per wall second seen on the link.
        rejected_messages: incoming traffic the link dropped, by reason (not from the locked
            vehicle: other_endpoint, other_system, other_component, before_vehicle_heartbeat;
            bad_frame; signing: unsigned, bad_signature, replay).
    """

    success: bool = False
    touchdown_tilt_deg: float | None = None
    touchdown_speed: float | None = None
    distance_to_goal: float | None = None
    offboard_s: float = 0.0
    offboard_start_s: float | None = None
    failsafe: str | None = None
    failsafe_latency_ms: float | None = None
    tick_ms_p50: float | None = None
    tick_ms_p99: float | None = None
    inference_us_p50: float | None = None
    inference_us_p99: float | None = None
    state_age_ms_p50: float | None = None
    ticks: int = 0
    skipped_ticks: int = 0
    controller: str = ""
    dry_run: bool = False
    landed_by: str | None = None
    final_distance_to_goal: float | None = None
    log: str | None = None
    speed_factor: float = 1.0
    rejected_messages: dict[str, int] = field(default_factory=dict)

    def add_loop_stats(self, stats: LoopStats) -> None:
        """Fill the timing percentiles from the loop's measurements."""
        self.ticks = len(stats.tick_ms)
        self.skipped_ticks = stats.skipped_ticks
        self.tick_ms_p50 = _percentile(stats.tick_ms, 50)
        self.tick_ms_p99 = _percentile(stats.tick_ms, 99)
        self.inference_us_p50 = _percentile(stats.inference_us, 50)
        self.inference_us_p99 = _percentile(stats.inference_us, 99)
        self.state_age_ms_p50 = _percentile(stats.state_age_ms, 50)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready values (NaN becomes null)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}

    def write(self, path: str | Path) -> None:
        """Write the report as JSON."""
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        except OSError as error:
            raise AtmoError(f"cannot write report {path}: {error.strerror}") from None

    def summary(self) -> str:
        """Human-readable lines for the terminal."""
        def fmt(value: float | None, spec: str) -> str:
            return "-" if value is None else format(value, spec)

        verdict = "SUCCESS" if self.success else "FAILED"
        if self.dry_run:
            verdict = "DRY RUN (not armed)"
        lines = [
            f"landing report ({self.controller}): {verdict}",
            f"  touchdown tilt     {fmt(self.touchdown_tilt_deg, '.1f')} deg (>= 60 wanted)",
            f"  touchdown speed    {fmt(self.touchdown_speed, '.2f')} m/s down (<= 1.0)",
            f"  distance to goal   {fmt(self.distance_to_goal, '.2f')} m (< 0.4)",
            f"  offboard           {self.offboard_s:.2f} s, {self.ticks} ticks",
            f"  failsafe           {self.failsafe or 'none'}",
            f"  tick               p50 {fmt(self.tick_ms_p50, '.3f')} ms, "
            f"p99 {fmt(self.tick_ms_p99, '.3f')} ms (state received -> command sent)",
            f"  inference          p50 {fmt(self.inference_us_p50, '.1f')} us, "
            f"p99 {fmt(self.inference_us_p99, '.1f')} us",
        ]
        if self.failsafe_latency_ms is not None:
            lines.append(f"  failsafe latency   {self.failsafe_latency_ms:.0f} ms of vehicle time")
        if self.skipped_ticks:
            lines.append(f"  loop behind        {self.skipped_ticks} ticks skipped (a newer "
                         "estimate was waiting)")
        if self.rejected_messages:
            lines.append("  rejected messages  " + ", ".join(
                f"{reason} {count}" for reason, count in self.rejected_messages.items()))
        if self.log:
            lines.append(f"  flight log         {self.log}")
        return "\n".join(lines)
