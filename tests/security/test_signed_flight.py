"""End to end with signing: `atmo-deploy fly --sim --signing-key` flies the shipped policy
while an attacker on loopback, without the key, tries to arm, disarm, change the mode, set a
parameter and take over offboard on the emulator, and spoofs ODOMETRY and an autopilot
HEARTBEAT to the runtime's port. The landing bars hold, every attempt is rejected and counted
(the emulator's summary, the runtime's report and log). Then the refusals: a vehicle that
signs and a runtime without the key, and the reverse, each one line and exit 2."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import json
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from atmo_deploy import signing
from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.runtime.sim import free_udp_port

REPO = Path(__file__).resolve().parents[2]
POLICY = REPO / "policies" / "atmo" / "policy.onnx"
SPEED = 2.0

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not POLICY.is_file(), reason=f"no shipped policy at {POLICY}"),
]


class Attacker(threading.Thread):
    """Everything a ground station without the key might try, at 100 Hz, until stopped."""

    def __init__(self, runtime_port: int, emulator_port: int) -> None:
        super().__init__(daemon=True)
        self.runtime = ("127.0.0.1", runtime_port)
        self.emulator = ("127.0.0.1", emulator_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.as_vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # spoofs PX4
        self.as_ground = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.stop = threading.Event()
        self.to_runtime = 0
        self.to_emulator = 0

    def _to_runtime(self, message: mavlink2.MAVLink_message) -> None:
        self.sock.sendto(message.pack(self.as_vehicle), self.runtime)
        self.to_runtime += 1

    def _to_emulator(self, message: mavlink2.MAVLink_message) -> None:
        self.sock.sendto(message.pack(self.as_ground), self.emulator)
        self.to_emulator += 1

    def run(self) -> None:
        ground, vehicle = self.as_ground, self.as_vehicle
        tick = 0
        while not self.stop.wait(0.01):
            tick += 1
            # a spoofed estimate 3 m away, falling fast, rolled 90 deg: would fly it into
            # the ground if the runtime believed it
            self._to_runtime(vehicle.odometry_encode(
                int(time.monotonic() * 1e6), 1, 1, 3.0, -2.0, -0.2, [0.7071, 0.7071, 0.0, 0.0],
                0.0, 0.0, 3.0, 0.0, 0.0, 0.0, [0.0] * 21, [0.0] * 21, 0, 8, 100))
            if tick % 50 == 1:
                self._to_runtime(vehicle.heartbeat_encode(2, 12, 129, 100925440, 4))
            attempts = [
                ground.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # disarm!
                ground.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                ground.command_long_encode(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0),  # Land
                ground.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.01,
                                        mavlink2.MAV_PARAM_TYPE_REAL32),
                ground.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * 8),
                ground.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),  # Offboard
            ]
            self._to_emulator(attempts[tick % len(attempts)])
        self.sock.close()


def _write_key(path: Path) -> Path:
    signing.write_key_file(path)
    return path


def test_signed_flight_lands_while_an_attacker_without_the_key_tries_everything(tmp_path):
    key = _write_key(tmp_path / "vehicle.key")
    log = tmp_path / "flight.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim", "--speed",
         f"{SPEED:g}", "--policy", str(POLICY), "--signing-key", str(key), "--log", str(log),
         "--report", str(tmp_path / "report.json"), "--stale-limit-ms", "300"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, MAVLINK20="1"))
    lines: list[str] = []
    attacker = None
    try:
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line)
            started = re.search(r"--mavlink udpout://127\.0\.0\.1:(\d+)", line)
            if started and attacker is None:
                runtime_port = int(started.group(1))
            if "estimate:" in line and attacker is None:
                hil = log.with_suffix(".hil.txt").read_text()
                emulator_port = int(re.search(r"listening on udp [\d.]+:(\d+)", hil).group(1))
                attacker = Attacker(runtime_port, emulator_port)
                attacker.start()
            if "touchdown:" in line and attacker is not None:
                attacker.stop.set()
        process.wait(timeout=120)
    finally:
        if attacker is not None:
            attacker.stop.set()
            attacker.join(timeout=5)
        if process.poll() is None:
            process.kill()
    output = "".join(lines)
    assert process.returncode == 0, output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["success"] and report["failsafe"] is None, output
    assert report["touchdown_tilt_deg"] >= 60.0 and report["touchdown_speed"] <= 1.0
    assert attacker is not None and attacker.to_runtime > 200 and attacker.to_emulator > 200
    rejected = report["rejected_messages"]
    assert rejected.get("other_endpoint", 0) >= attacker.to_runtime * 0.9, rejected
    assert "second_autopilot" in output or "another autopilot" in output
    # the emulator rejected every attempt (its summary line at stop)
    hil = log.with_suffix(".hil.txt").read_text()
    count = int(re.search(r"rejected \(signing\) (\d+)", hil).group(1))
    assert count >= attacker.to_emulator * 0.9, hil[-400:]
    assert "MAVLink signing on" in hil
    events = [m for _, m in read_flight_log(log).messages(TOPICS.events)]
    kinds = {e["kind"] for e in events}
    assert {"vehicle", "second_autopilot", "rejected_messages"} <= kinds, kinds


def _serve(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, int]:
    port = free_udp_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "atmo_deploy.hil.cli", "serve", "--mavlink",
         f"udpout://127.0.0.1:{port}", "--mavlink-bind", "127.0.0.1:0", "--speed", "2", *args],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return process, port


@pytest.mark.parametrize("who_has_the_key", ["vehicle", "runtime"])
def test_signing_mismatch_is_refused_before_arming(tmp_path, who_has_the_key):
    key = _write_key(tmp_path / "vehicle.key")
    vehicle_args = ("--signing-key", str(key)) if who_has_the_key == "vehicle" else ()
    runtime_args = ("--signing-key", str(key)) if who_has_the_key == "runtime" else ()
    emulator, port = _serve(tmp_path, *vehicle_args)
    try:
        result = subprocess.run(
            [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--policy", str(POLICY),
             "--connect", f"udpin://127.0.0.1:{port}", "--log", str(tmp_path / "f.mcap"),
             *runtime_args], capture_output=True, text=True, timeout=60,
            env=dict(os.environ, MAVLINK20="1"))
    finally:
        emulator.terminate()
        emulator.wait(timeout=20)
    errors = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stdout + result.stderr
    assert len(errors) == 1 and errors[0].startswith("atmo-deploy: error: "), errors
    assert ("signs its MAVLink" if who_has_the_key == "vehicle" else "unsigned") in errors[0]
    assert "arming:" not in result.stdout and "arm:" not in result.stdout


def test_group_readable_key_is_refused_with_one_line(tmp_path):
    key = _write_key(tmp_path / "vehicle.key")
    key.chmod(0o644)
    result = subprocess.run(
        [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim", "--policy",
         str(POLICY), "--signing-key", str(key), "--log", str(tmp_path / "f.mcap")],
        capture_output=True, text=True, timeout=60, env=dict(os.environ, MAVLINK20="1"))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "chmod 600" in result.stderr
    assert "starting the emulator" not in result.stdout
