"""``atmo-bench disturbance --backend hil``: a subset of the push grid through the full path.

Each push is flown by ``atmo-deploy fly --sim`` (the runtime, over MAVLink on loopback, against
``atmo-hil serve`` with its sensors and EKF). The emulator's scenario times are vehicle time
since it started, so a first flight without a push measures when offboard begins; the flights
are deterministic in vehicle time (lockstep-free but seeded), so each push is then scheduled
0.5 s after that hand-over (the hand-over may shift by a control tick between flights; the
measured push time is recorded). The hand-over height is the MuJoCo benchmark's start height,
so each HIL row can be set against the MuJoCo row of the same push to read the gap.

With ``--ray`` every flight (runtime + emulator, a process pair on loopback) is one Ray task:
the calibration flights first, then all pushes at once, as many at a time as the cluster has
CPUs.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from atmo_deploy.bench.grid import (
    PUSH_DURATION_S,
    PUSH_START_S,
    condition_efficiency,
    push_forces_body,
    push_unit_n,
)
from atmo_deploy.bench.results import ResultRow
from atmo_deploy.bench.runners import MODEL_BASED, BenchConditions, Pushes
from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import load_vehicle


def subset_indices(size: int, count: int) -> np.ndarray:
    """``count`` push indices spread evenly over a grid of ``size`` pushes."""
    if count < 1:
        raise AtmoError("--subset must be at least 1")
    return np.unique(np.linspace(0, size - 1, min(count, size)).round().astype(int))


@dataclass(frozen=True)
class HilFlight:
    """One flight of ``atmo-deploy fly --sim``: the runtime and its own ``atmo-hil serve``.

    Attributes:
        name: label (``mpc-calib``, ``mpc-nominal-3``, ...).
        controller: ``mpc`` or a policy label.
        scenario: the emulator scenario (seed, motor lag, pushes, rotor faults).
        policy: absolute policy path for a policy controller, else None.
        vehicle: absolute vehicle.yaml, or None for ATMO.
        speed: emulator speed-up (vehicle s per wall s).
        stale_limit_ms: the runtime's stale-estimate failsafe (ms of vehicle time).
    """

    name: str
    controller: str
    scenario: dict
    policy: str | None
    vehicle: str | None
    speed: float
    stale_limit_ms: float


def fly(flight: HilFlight) -> dict:
    """Fly one flight (here, or as a Ray task) and return its landing report.

    Everything stays in a temporary directory of the machine that flies; the runtime picks a
    free UDP port on 127.0.0.1 for its emulator (``atmo-deploy fly --sim``), so flights that
    share a machine never share a port.
    """
    with tempfile.TemporaryDirectory(prefix=f"atmo-bench-hil-{flight.name}-") as tmp:
        workdir = Path(tmp)
        scenario_path = workdir / "scenario.yaml"
        scenario_path.write_text(yaml.safe_dump(flight.scenario))
        report = workdir / "report.json"
        command = [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim",
                   "--controller", "mpc" if flight.controller in MODEL_BASED else "rl",
                   "--scenario", str(scenario_path), "--speed", str(flight.speed),
                   "--takeoff-alt", str(BenchConditions().start_height_m),
                   "--stale-limit-ms", str(flight.stale_limit_ms),
                   "--log", str(workdir / "flight.mcap"), "--report", str(report)]
        if flight.policy is not None:
            command += ["--policy", flight.policy]
        if flight.vehicle is not None:
            command += ["--vehicle", flight.vehicle]
        result = subprocess.run(command, capture_output=True, text=True, timeout=600,
                                preexec_fn=_unblock_interrupt)
        if not report.exists():
            last = (result.stderr.strip().splitlines() or ["no output"])[-1]
            raise AtmoError(f"HIL flight {flight.name} produced no report: {last}")
        return json.loads(report.read_text())


def _unblock_interrupt() -> None:
    """In the flight's process, before it starts: accept SIGINT again. A Ray worker blocks it
    and children inherit the mask, so the runtime's SIGINT to its emulator (the clean stop
    that finalises the log) went unheard and each flight waited 10 s for the kill."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _fly_all(flights: list[HilFlight], ray_address: str | None,
             progress: Callable[[int], None]) -> list[dict]:
    """Reports of ``flights`` in order: one Ray task each with ``ray_address``, else one after
    the other here."""
    if ray_address is None:
        reports = []
        for flight in flights:
            reports.append(fly(flight))
            progress(1)
        return reports
    from atmo_deploy.scale.cluster import connect, run_tasks, values

    with connect(ray_address):
        outcomes = run_tasks(fly, flights, on_done=lambda _i, _o: progress(1))
    return values(outcomes, "HIL flight")


def _row(controller: str, condition: str, angle: float, magnitude: float,
         report: dict) -> ResultRow:
    def number(key: str) -> float:
        value = report.get(key)
        return math.nan if value is None else float(value)

    return ResultRow(
        controller=controller, condition=condition, seed=0, angle_deg=angle,
        magnitude_cT=magnitude, touchdown_speed=number("touchdown_speed"),
        final_distance=number("distance_to_goal"),
        touchdown_tilt_deg=number("touchdown_tilt_deg"),
        success=bool(report.get("success")), terminated=report.get("failsafe") is not None,
    )


def run_hil(args: argparse.Namespace, controllers: list[str], conditions: list[str],
            pushes: Pushes) -> tuple[list[ResultRow], dict]:
    """Fly ``pushes`` per controller and condition through atmo-deploy and atmo-hil: first a
    calibration flight per controller (the hand-over time), then every push; with
    ``args.ray`` each flight is one Ray task."""
    vehicle = load_vehicle(args.vehicle)
    angles, magnitudes = pushes
    forces = push_forces_body(angles, magnitudes, push_unit_n(vehicle))
    policy = None if args.policy is None else str(Path(args.policy).resolve())
    vehicle_path = None if args.vehicle is None else str(Path(args.vehicle).resolve())

    def flight(controller: str, name: str, scenario: dict) -> HilFlight:
        return HilFlight(name=name, controller=controller, scenario=scenario,
                         policy=None if controller in MODEL_BASED else policy,
                         vehicle=vehicle_path, speed=args.hil_speed,
                         stale_limit_ms=args.hil_stale_limit_ms)

    started = time.perf_counter()
    with tqdm(total=len(controllers) * (len(conditions) * len(angles) + 1),
              desc="atmo-bench hil", unit="flight", file=sys.stderr,
              disable=args.quiet) as bar:
        calibrations = _fly_all([flight(c, f"{c}-calib", {"seed": 0}) for c in controllers],
                                args.ray, bar.update)
        handovers: dict[str, float] = {}
        for controller, calibration in zip(controllers, calibrations, strict=True):
            handover = calibration.get("offboard_start_s")
            if handover is None:
                raise AtmoError(f"{controller}: the calibration flight never reached offboard "
                                f"(failsafe: {calibration.get('failsafe')})")
            handovers[controller] = float(handover)
        plan = [(controller, condition, i) for controller in controllers
                for condition in conditions for i in range(len(angles))]
        flights = [flight(controller, f"{controller}-{condition}-{i}",
                          _push_scenario(handovers[controller], forces[i], condition))
                   for controller, condition, i in plan]
        reports = _fly_all(flights, args.ray, bar.update)
    rows = [_row(controller, condition, float(angles[i]), float(magnitudes[i]), report)
            for (controller, condition, i), report in zip(plan, reports, strict=True)]
    every = [*zip([f"{c}-calib" for c in controllers], calibrations, strict=True),
             *((flight.name, report) for flight, report in zip(flights, reports, strict=True))]
    config = {"grid": args.grid, "backend": "hil",
              "pushes": [[float(a), float(m)] for a, m in zip(angles, magnitudes, strict=True)],
              "speed": args.hil_speed, "stale_limit_ms": args.hil_stale_limit_ms,
              "handover_s": handovers, "policy": args.policy,
              "vehicle": args.vehicle or "ATMO defaults", "ray": args.ray,
              "flights": {name: _loop_figures(report) for name, report in every},
              "wall_s": time.perf_counter() - started}
    return rows, config


#: What the summary keeps of each flight's landing report: why a flight failed, and whether
#: its control loop kept pace with the emulator (state age, ticks run and skipped).
LOOP_FIGURES = ("success", "failsafe", "offboard_start_s", "offboard_s", "ticks",
                "skipped_ticks", "state_age_ms_p50", "tick_ms_p99", "inference_us_p99")


def _loop_figures(report: dict) -> dict:
    return {key: report.get(key) for key in LOOP_FIGURES}


def _push_scenario(handover_s: float, force_flu: np.ndarray, condition: str) -> dict:
    """The emulator scenario of one push: 0.5 s after the hand-over to offboard, for 0.1 s,
    body FLU force (N); the condition's rotor efficiency from the hand-over on."""
    scenario: dict = {"seed": 0, "motor_time_constant": BenchConditions().motor_time_constant_s,
                      "pushes": [{"time": handover_s + PUSH_START_S,
                                  "duration": PUSH_DURATION_S,
                                  "force": [float(v) for v in force_flu], "frame": "body_flu"}]}
    efficiency = condition_efficiency(condition)
    if efficiency is not None:
        scenario["rotor_faults"] = [{"time": handover_s, "efficiency": list(efficiency)}]
    return scenario


def sim_to_sim_gap(hil: list[ResultRow], mujoco: list[ResultRow]) -> dict:
    """Per push, HIL minus MuJoCo touchdown speed (m/s) and final distance (m), and the means.

    Rows pair on (controller, condition, angle, magnitude); a metric missing on either side
    (no touchdown) gives no difference for that push.
    """
    reference = {(r.controller, r.condition, r.angle_deg, r.magnitude_cT): r for r in mujoco}
    pairs = []
    for row in hil:
        other = reference.get((row.controller, row.condition, row.angle_deg, row.magnitude_cT))
        if other is None:
            continue
        pairs.append({
            "controller": row.controller, "condition": row.condition,
            "angle_deg": row.angle_deg, "magnitude_cT": row.magnitude_cT,
            "touchdown_speed": _difference(row.touchdown_speed, other.touchdown_speed),
            "final_distance": _difference(row.final_distance, other.final_distance),
            "success_hil": row.success, "success_mujoco": other.success,
        })
    means = {}
    for metric in ("touchdown_speed", "final_distance"):
        values = [abs(p[metric]) for p in pairs if p[metric] is not None]
        means[f"{metric}_mean_abs"] = float(np.mean(values)) if values else None
    agreement = [p["success_hil"] == p["success_mujoco"] for p in pairs]
    means["success_agreement"] = float(np.mean(agreement)) if agreement else None
    return {"pushes": pairs, **means}


def _difference(a: float, b: float) -> float | None:
    return None if math.isnan(a) or math.isnan(b) else float(a - b)
