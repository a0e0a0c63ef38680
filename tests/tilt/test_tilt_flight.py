"""The shipped policy flown with the tilt on the RoboClaw driver, against the emulator.

Two real processes on loopback: ``atmo-hil serve --tilt-device roboclaw`` (MuJoCo, MAVLink and
the emulated RoboClaw on a pty) and ``atmo-deploy fly --tilt roboclaw:<pty>``; the emulator's
ground-truth log is the witness of the true tilt.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from tilt_flight import POLICY, Emulator, fly_command

from atmo_deploy.flightlog import TOPICS, read_flight_log

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not POLICY.is_file(), reason=f"no shipped policy at {POLICY}"),
]

ENV = dict(os.environ, MAVLINK20="1")


def _truth_tilt(emulator: Emulator) -> np.ndarray:
    """(vehicle µs, true tilt rad) of the emulator's encoder (0.1 deg steps, 100 Hz)."""
    log = read_flight_log(emulator.truth)
    return np.array([(m["timestamp"], m["angle"]) for _, m in log.messages(TOPICS.tilt_angle)])


def _touchdown_state_stamp(flight_log) -> int:
    """Vehicle µs of the state the last controller tick before the touchdown used."""
    events = [m for _, m in flight_log.messages(TOPICS.events)]
    touchdown = next(m["timestamp"] for m in events if m["detail"].startswith("touchdown"))
    ticks = [m["timestamp_sample"] for _, m in flight_log.messages(TOPICS.actuator_motors_in)
             if m["timestamp"] <= touchdown]
    return ticks[-1]


def test_lands_through_the_roboclaw_with_corrupted_bytes(tmp_path):
    with Emulator(tmp_path, "--roboclaw-corrupt-every", "40") as emulator:
        result = subprocess.run(fly_command(emulator, tmp_path), capture_output=True,
                                text=True, timeout=150, env=ENV)
        hil = emulator.stop()
    stdout = result.stdout + result.stderr
    assert (tmp_path / "report.json").is_file(), stdout
    report = json.loads((tmp_path / "report.json").read_text())
    # the same bars as the emulator's own tilt path (tests/runtime/test_runtime_flight_e2e.py)
    assert result.returncode == 0, stdout
    assert report["success"] and report["failsafe"] is None, stdout
    assert report["touchdown_tilt_deg"] >= 60.0
    assert report["touchdown_speed"] <= 1.0
    assert report["distance_to_goal"] <= 0.4
    # the touchdown tilt came from the RoboClaw's encoder and matches the emulator's truth
    log = read_flight_log(tmp_path / "flight.mcap")
    truth = _truth_tilt(emulator)
    true_deg = math.degrees(np.interp(_touchdown_state_stamp(log), truth[:, 0], truth[:, 1]))
    print(f"touchdown tilt: encoder {report['touchdown_tilt_deg']:.2f} deg, "
          f"truth {true_deg:.2f} deg")
    assert abs(report["touchdown_tilt_deg"] - true_deg) < 1.0
    # corrupted replies were retried and logged as link errors, never a crash or a fault
    corrupted = int(re.search(r"corrupted (\d+)", hil).group(1))
    link_errors = [m for _, m in log.messages(TOPICS.events) if m["kind"] == "tilt_link_error"]
    assert corrupted >= 5, hil
    assert len(link_errors) >= corrupted, (corrupted, len(link_errors))
    assert re.search(r"RoboClaw link errors \d+ \(each retried\)", stdout)
    assert "Traceback" not in stdout


def test_lands_through_the_roboclaw_over_dds(tmp_path, monkeypatch):
    from atmo_deploy.px4.dds import loopback_environment
    from atmo_deploy.runtime.links.options import free_dds_domain

    for name, value in loopback_environment({}).items():  # DDS on 127.0.0.1 only
        monkeypatch.setenv(name, value)
    domain = free_dds_domain()
    with Emulator(tmp_path, "--dds", "--dds-domain", str(domain)) as emulator:
        result = subprocess.run(fly_command(emulator, tmp_path, dds_domain=domain),
                                capture_output=True, text=True, timeout=150,
                                env=dict(os.environ, MAVLINK20="1"))
        emulator.stop()
    assert (tmp_path / "report.json").is_file(), result.stdout + result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert result.returncode == 0, result.stdout
    assert report["success"] and report["failsafe"] is None
    assert report["touchdown_tilt_deg"] >= 60.0 and report["touchdown_speed"] <= 1.0
    truth = _truth_tilt(emulator)
    log = read_flight_log(tmp_path / "flight.mcap")
    true_deg = math.degrees(np.interp(_touchdown_state_stamp(log), truth[:, 0], truth[:, 1]))
    print(f"DDS touchdown tilt: encoder {report['touchdown_tilt_deg']:.2f} deg, "
          f"truth {true_deg:.2f} deg")
    assert abs(report["touchdown_tilt_deg"] - true_deg) < 1.0


def test_sigkill_mid_transition_stops_the_tilt_motor_within_150_ms(tmp_path):
    with Emulator(tmp_path) as emulator:
        runtime = subprocess.Popen(fly_command(emulator, tmp_path), stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True, env=ENV)
        said = []
        try:
            for line in runtime.stdout:
                said.append(line)
                if "offboard:" in line and "flying" in line:
                    break
            assert runtime.poll() is None, f"the flight ended before offboard: {''.join(said)}"
            time.sleep(0.4)  # 0.8 s of vehicle time into the transition: the arm is moving
            killed = time.perf_counter()
            runtime.send_signal(signal.SIGKILL)
            runtime.wait(10)
            time.sleep(0.5)
        finally:
            runtime.kill()
            runtime.wait()
        emulator.stop()
    pattern = r"roboclaw M2 stopped \((.+)\) at wall ([\d.]+) s, vehicle ([\d.]+) s"
    stops = [(float(m.group(2)), m.group(1), float(m.group(3))) for _, line in emulator.lines
             if (m := re.search(pattern, line))]
    after = [(wall - killed, why, vehicle_s) for wall, why, vehicle_s in stops if wall >= killed]
    assert after, f"the motor did not stop after the kill: {stops}"
    latency, why, stopped_s = after[0]
    print(f"SIGKILL of atmo-deploy fly -> tilt motor stopped after {latency * 1e3:.1f} ms ({why})")
    assert why == "duty command"  # the watchdog process, not the controller's serial timeout
    assert latency < 0.150
    # the motor was running before the stop and never ran again after it
    applied = np.array([(m["timestamp"], m["rate"]) for _, m in
                        read_flight_log(emulator.truth).messages(TOPICS.tilt_command)])
    before, after_stop = applied[applied[:, 0] < stopped_s * 1e6], applied[
        applied[:, 0] > stopped_s * 1e6 + 5000]
    assert before[-1, 1] != 0.0 and len(after_stop) > 50
    assert np.all(after_stop[:, 1] == 0.0)


def test_stalled_encoder_is_the_failsafe_cause(tmp_path):
    # the encoder stops counting long before the hand-over (readings go on, frozen at the
    # flight configuration); the policy's first tilt commands meet an encoder that does not move
    with Emulator(tmp_path, "--roboclaw-encoder-stall-at", "3") as emulator:
        result = subprocess.run(fly_command(emulator, tmp_path), capture_output=True,
                                text=True, timeout=150, env=ENV)
    assert (tmp_path / "report.json").is_file(), result.stdout + result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert result.returncode == 1, result.stdout
    assert report["failsafe"] is not None and "tilt encoder stalled" in report["failsafe"]
    assert not report["success"] and report["offboard_s"] < 1.0


def test_lands_with_the_tilt_on_a_tilt_node_over_dds(tmp_path, monkeypatch):
    """fly over MAVLink, the tilt through ``atmo-deploy tilt-node`` (DDS) on the RoboClaw."""
    from atmo_deploy.px4.dds import loopback_environment
    from atmo_deploy.runtime.links.options import free_dds_domain

    for name, value in loopback_environment({}).items():  # DDS on 127.0.0.1 only
        monkeypatch.setenv(name, value)
    domain = str(free_dds_domain())
    with Emulator(tmp_path) as emulator:
        node = subprocess.Popen([sys.executable, "-m", "atmo_deploy.runtime.cli", "tilt-node",
                                 "--tilt", f"roboclaw:{emulator.pty}", "--dds-domain", domain],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            assert "serving rt/atmo/tilt_command" in node.stdout.readline()
            command = fly_command(emulator, tmp_path)
            command[command.index("--tilt") + 1] = f"dds:{domain}"
            result = subprocess.run(command, capture_output=True, text=True, timeout=150,
                                    env=dict(os.environ, MAVLINK20="1"))
        finally:
            node.send_signal(signal.SIGINT)
            said = node.communicate(timeout=15)[0]
        emulator.stop()
    assert node.returncode == 0, said
    report = json.loads((tmp_path / "report.json").read_text())
    assert result.returncode == 0, result.stdout + said
    assert report["success"] and report["touchdown_tilt_deg"] >= 60.0
    truth = _truth_tilt(emulator)
    log = read_flight_log(tmp_path / "flight.mcap")
    true_deg = math.degrees(np.interp(_touchdown_state_stamp(log), truth[:, 0], truth[:, 1]))
    assert abs(report["touchdown_tilt_deg"] - true_deg) < 1.0
