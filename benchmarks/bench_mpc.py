"""MPC baseline figures: solve time per tick over nominal landings, and the landing itself.

Solve time is the wall time of ``MPCController.act`` on ticks that ran an RTI step (linearise,
condense, QP), measured over ``REPEATS`` nominal landings from 1.25 m in MuJoCo, for the
paper's model (instantaneous motors, ``mpc``) and the optional motor-lag model
(``mpc motor_lag``). The target is the paper's 150 Hz (6.7 ms). The machines are shared, so the
note gives the load average, and the thread CPU time per tick is reported next to the wall time.
"""

from __future__ import annotations

import os
import time

import numpy as np

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.mpc import MPCConfig, MPCController
from atmo_deploy.simulate import fly_episode
from atmo_deploy.vehicle import Vehicle, load_vehicle

REPEATS = 3
DURATION_S = 4.0


class _Timed:
    """Records the MPC's own solve time and status after every tick."""

    def __init__(self, inner: MPCController) -> None:
        self.inner = inner
        self.name, self.control_period = inner.name, inner.control_period
        self.solve_ms: list[float] = []
        self.solve_cpu_ms: list[float] = []

    def reset(self) -> None:
        self.inner.reset()

    def act(self, state: VehicleState) -> Command:
        command = self.inner.act(state)
        if self.inner.last_status in ("ok", "hold"):
            self.solve_ms.append(self.inner.last_solve_ms)
            self.solve_cpu_ms.append(self.inner.last_solve_cpu_ms)
        return command


def _variant(vehicle: Vehicle, area: str, config: MPCConfig) -> list[dict]:
    timed = _Timed(MPCController(vehicle, config))
    started = time.perf_counter()
    results = [fly_episode(timed, vehicle, duration_s=DURATION_S) for _ in range(REPEATS)]
    episode_s = (time.perf_counter() - started) / REPEATS
    solve, cpu = np.asarray(timed.solve_ms), np.asarray(timed.solve_cpu_ms)
    outcome = results[-1].outcome
    load = f"{len(solve)} RTI ticks over {REPEATS} landings; load average {os.getloadavg()[0]:.1f}"
    cpu_note = "thread CPU time: leaves out preemption by other processes"
    return [
        {"area": area, "metric": "solve time per tick p50", "value": float(np.median(solve)),
         "unit": "ms", "note": load},
        {"area": area, "metric": "solve time per tick p99",
         "value": float(np.percentile(solve, 99)), "unit": "ms", "target": "<= 6.7", "note": load},
        {"area": area, "metric": "solve time per tick max", "value": float(solve.max()),
         "unit": "ms", "note": load},
        {"area": area, "metric": "solve CPU time per tick p50", "value": float(np.median(cpu)),
         "unit": "ms", "note": cpu_note},
        {"area": area, "metric": "solve CPU time per tick p99",
         "value": float(np.percentile(cpu, 99)), "unit": "ms", "note": cpu_note},
        {"area": area, "metric": "nominal landing touchdown tilt",
         "value": float(np.degrees(outcome.touchdown_tilt_rad[0])), "unit": "deg",
         "target": ">= 55", "note": "from 1.25 m, no disturbance (paper hardware: 60)"},
        {"area": area, "metric": "nominal landing touchdown speed",
         "value": float(outcome.touchdown_speed[0]), "unit": "m/s", "target": "<= 1.2",
         "note": "vertical, just before wheel contact (paper hardware: 1.0)"},
        {"area": area, "metric": "nominal landing touchdown distance",
         "value": float(outcome.touchdown_distance[0]), "unit": "m", "target": "< 0.4"},
        {"area": area, "metric": "episode wall time", "value": episode_s, "unit": "s",
         "note": f"{DURATION_S:.0f} s simulated, MPC + MuJoCo, one core"},
    ]


def run() -> list[dict]:
    vehicle = load_vehicle(None)
    return (_variant(vehicle, "mpc", MPCConfig())
            + _variant(vehicle, "mpc motor_lag", MPCConfig(motor_lag=True)))


if __name__ == "__main__":
    for row in run():
        print(row)
