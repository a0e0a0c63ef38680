"""atmo-hil emulator: real-time factor as fast as possible and step jitter when paced.

Runs the in-process :class:`~atmo_deploy.hil.emulator.Emulator` with its MAVLink server live
(telemetry packed and sent over UDP loopback at the default rates) through a take-off and hover,
the same code path as ``atmo-hil serve --speed 0``. The baseline is bare ``mj_step`` of the same
model in the same run.
"""

from __future__ import annotations

import math
import os
import socket
import statistics
import time

import mujoco

from atmo_deploy.hil.emulator import Emulator, EmulatorConfig
from atmo_deploy.vehicle import load_vehicle

FLIGHT_S = 10.0
REPEATS = 3
JITTER_S = 3.0


def _flight(speed: float, realtime: bool, duration_s: float) -> Emulator:
    """Arm, take off and hover for ``duration_s`` of vehicle time; telemetry goes to a bound
    (unread) loopback socket, as to a client that is listening."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]
        emulator = Emulator(EmulatorConfig(load_vehicle(None), speed=speed, realtime=realtime,
                                           mavlink=f"udpout://127.0.0.1:{port}",
                                           bind="127.0.0.1:0"))
        emulator.start()
        try:
            emulator.run_for(0.6)
            emulator.commander.arm(emulator.time_s, emulator.estimate, force=False)
            emulator.commander.takeoff(math.nan, emulator.time_s, emulator.estimate)
            emulator.run_for(duration_s - 0.6)
        finally:
            emulator.stop()
    return emulator


def _rtf() -> tuple[float, float]:
    """(vehicle time / wall time, vehicle time / CPU time of this process)."""
    started, cpu = time.perf_counter(), time.process_time()
    emulator = _flight(0.0, False, FLIGHT_S)
    return (emulator.time_s / (time.perf_counter() - started),
            emulator.time_s / (time.process_time() - cpu))


def _physics_rtf() -> float:
    emulator = Emulator(EmulatorConfig(load_vehicle(None), mavlink=None))
    model, data = emulator.physics.model, emulator.physics.data
    steps = round(FLIGHT_S / model.opt.timestep)
    started = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    return FLIGHT_S / (time.perf_counter() - started)


def run() -> list[dict]:
    """Benchmark rows (see benchmarks/run.py)."""
    runs = [_rtf() for _ in range(REPEATS)]
    rtf = statistics.median(r[0] for r in runs)
    rtf_cpu = statistics.median(r[1] for r in runs)
    physics = statistics.median(_physics_rtf() for _ in range(REPEATS))
    paced = _flight(1.0, True, JITTER_S)
    load = os.getloadavg()[0]
    rows = [
        {"area": "hil", "metric": "real-time factor, --speed 0 (physics+EKF+control+MAVLink)",
         "value": rtf, "unit": "x", "target": ">= 20",
         "note": f"median of {REPEATS} x {FLIGHT_S:.0f} s take-off + hover, telemetry live;"
                 f" load average {load:.1f} on {os.cpu_count()} cores"},
        {"area": "hil", "metric": "real-time factor per CPU second, --speed 0",
         "value": rtf_cpu, "unit": "x",
         "note": "vehicle time / process CPU time: what one free core gives"},
        {"area": "hil", "metric": "real-time factor, bare mj_step (baseline)",
         "value": physics, "unit": "x", "note": "same model, same run"},
        {"area": "hil", "metric": "emulator / bare physics", "value": rtf / physics,
         "unit": "ratio"},
        {"area": "hil", "metric": "--realtime step lateness p50",
         "value": paced.pacing.percentile_ms(50), "unit": "ms",
         "note": f"{len(paced.pacing.lateness_s)} steps of 5 ms, "
                 f"{'SCHED_FIFO' if paced.realtime_priority else 'normal priority'}"},
        {"area": "hil", "metric": "--realtime step lateness p99",
         "value": paced.pacing.percentile_ms(99), "unit": "ms", "target": "< 1"},
        {"area": "hil", "metric": "--realtime step lateness max",
         "value": paced.pacing.percentile_ms(100), "unit": "ms"},
    ]
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
