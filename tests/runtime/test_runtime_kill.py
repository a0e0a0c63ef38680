"""A killed runtime leaves a readable flight log, and its emulator child goes with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from atmo_deploy.flightlog import TOPICS, read_flight_log

pytestmark = pytest.mark.realtime


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def test_sigkill_leaves_a_readable_log_and_stops_the_emulator(untrained_bundle, tmp_path):
    log_path = tmp_path / "flight.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim", "--speed", "2",
         "--policy", str(untrained_bundle / "policy.onnx"), "--log", str(log_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, MAVLINK20="1"))
    emulator: list[int] = []
    try:
        for line in process.stdout:
            if "takeoff:" in line:
                break
        emulator = _children(process.pid)
        time.sleep(1.5)  # > the 1 s flush interval
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
        deadline = time.monotonic() + 15.0
        while emulator and Path(f"/proc/{emulator[0]}").exists() \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        assert emulator and not Path(f"/proc/{emulator[0]}").exists(), "emulator outlived"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for pid in emulator:
            if Path(f"/proc/{pid}").exists():
                os.kill(pid, signal.SIGKILL)
    log = read_flight_log(log_path)
    stamps = log.arrays(TOPICS.vehicle_odometry, "timestamp") * 1e-6
    assert len(stamps) > 100
    phases = [m["detail"] for _, m in log.messages(TOPICS.events) if m["kind"] == "phase"]
    assert any(p.startswith("takeoff:") for p in phases)
    assert stamps[-1] > 2.5  # take-off began at about 2 s of vehicle time: data after it
