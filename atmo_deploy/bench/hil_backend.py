"""``atmo-bench disturbance --backend hil``: a subset of the push grid through the full path.

Each push is flown by ``atmo-deploy fly --sim`` (the runtime, over MAVLink on loopback, against
``atmo-hil serve`` with its sensors and EKF). The emulator's scenario times are vehicle time
since it started, so a first flight without a push measures when offboard begins; the flights
are deterministic in vehicle time (lockstep-free but seeded), so each push is then scheduled
0.5 s after that hand-over (the hand-over may shift by a control tick between flights; the
measured push time is recorded). The hand-over height is the MuJoCo benchmark's start height,
so each HIL row can be set against the MuJoCo row of the same push to read the gap.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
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
from atmo_deploy.bench.runners import BenchConditions, Pushes
from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import load_vehicle


def subset_indices(size: int, count: int) -> np.ndarray:
    """``count`` push indices spread evenly over a grid of ``size`` pushes."""
    if count < 1:
        raise AtmoError("--subset must be at least 1")
    return np.unique(np.linspace(0, size - 1, min(count, size)).round().astype(int))


def _fly(args: argparse.Namespace, controller: str, scenario: dict, workdir: Path,
         name: str) -> dict:
    scenario_path = workdir / f"{name}.yaml"
    scenario_path.write_text(yaml.safe_dump(scenario))
    report = workdir / f"{name}.json"
    command = [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim",
               "--controller", "rl" if controller not in ("mpc",) else "mpc",
               "--scenario", str(scenario_path), "--speed", str(args.hil_speed),
               "--takeoff-alt", str(BenchConditions().start_height_m),
               "--stale-limit-ms", str(args.hil_stale_limit_ms),
               "--log", str(workdir / f"{name}.mcap"), "--report", str(report)]
    if controller != "mpc":
        command += ["--policy", str(args.policy)]
    if args.vehicle:
        command += ["--vehicle", args.vehicle]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if not report.exists():
        last = (result.stderr.strip().splitlines() or ["no output"])[-1]
        raise AtmoError(f"HIL flight {name} produced no report: {last}")
    return json.loads(report.read_text())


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
    """Fly ``pushes`` per controller and condition through atmo-deploy and atmo-hil."""
    vehicle = load_vehicle(args.vehicle)
    angles, magnitudes = pushes
    indices = range(len(angles))
    forces = push_forces_body(angles, magnitudes, push_unit_n(vehicle))
    rows: list[ResultRow] = []
    handovers: dict[str, float] = {}
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="atmo-bench-hil-") as tmp, tqdm(
            total=len(controllers) * len(conditions) * (len(indices) + 1), desc="atmo-bench hil",
            unit="flight", file=sys.stderr, disable=args.quiet) as bar:
        workdir = Path(tmp)
        for controller in controllers:
            calibration = _fly(args, controller, {"seed": 0}, workdir, f"{controller}-calib")
            bar.update(1)
            handover = calibration.get("offboard_start_s")
            if handover is None:
                raise AtmoError(f"{controller}: the calibration flight never reached offboard "
                                f"(failsafe: {calibration.get('failsafe')})")
            handovers[controller] = float(handover)
            for condition in conditions:
                efficiency = condition_efficiency(condition)
                for i in indices:
                    scenario: dict = {"seed": 0, "motor_time_constant":
                                      BenchConditions().motor_time_constant_s,
                                      "pushes": [{"time": float(handover) + PUSH_START_S,
                                                  "duration": PUSH_DURATION_S,
                                                  "force": [float(v) for v in forces[i]],
                                                  "frame": "body_flu"}]}
                    if efficiency is not None:
                        scenario["rotor_faults"] = [{"time": float(handover),
                                                     "efficiency": list(efficiency)}]
                    report = _fly(args, controller, scenario, workdir,
                                  f"{controller}-{condition}-{i}")
                    rows.append(_row(controller, condition, float(angles[i]),
                                     float(magnitudes[i]), report))
                    bar.update(1)
    config = {"grid": args.grid, "backend": "hil",
              "pushes": [[float(a), float(m)] for a, m in zip(angles, magnitudes, strict=True)],
              "speed": args.hil_speed, "stale_limit_ms": args.hil_stale_limit_ms,
              "handover_s": handovers, "policy": args.policy,
              "vehicle": args.vehicle or "ATMO defaults",
              "wall_s": time.perf_counter() - started}
    return rows, config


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
