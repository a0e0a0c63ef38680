"""End to end: `atmo-deploy fly --sim` flies the shipped policy against `atmo-hil serve`.

Three processes talk over UDP on loopback: this test, `atmo-deploy fly` (the runtime) and the
emulator it starts. The emulator runs faster than real time (`--speed`); every threshold is in
vehicle time. The emulator's own ground-truth log (`--hil-log`) is the independent witness of
what reached the vehicle and when.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from flight_process import fly_until_offboard
from runtime_helpers import POLICY_DIR

from atmo_deploy.flightlog import TOPICS, read_flight_log

POLICY = POLICY_DIR / "policy.onnx"
SPEED = 2.0
#: This shared 2-core VM sometimes leaves a process unscheduled for ~100 ms. Flights that test
#: something else fly with a 300 ms stale-estimate limit (150 ms of wall time at 2x); the
#: telemetry-cut test flies the default 100 ms limit in real time.
RELAXED = ("--stale-limit-ms", "300")
#: The hand-over happens 6-7 s after the emulator starts (estimate ready, 1 s of telemetry,
#: arm, a 3-4 s take-off to 1.25 m, 1.2 s of stream); the policy lands about 3 s later. The
#: test checks that the cut does fall in offboard.
CUT_START_S, CUT_END_S = 8.0, 11.0

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not POLICY.is_file(),
                       reason=f"no shipped policy at {POLICY} (atmo-train issue)"),
]


def _command(tmp_path: Path, *extra: str, speed: float = SPEED,
             policy: Path = POLICY) -> list[str]:
    return [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim", "--speed",
            f"{speed:g}", "--policy", str(policy), "--log", str(tmp_path / "flight.mcap"),
            "--report", str(tmp_path / "report.json"), *extra]


def _fly(tmp_path: Path, *extra: str, timeout_s: float = 120.0, speed: float = SPEED,
         policy: Path = POLICY) -> tuple[int, dict, str]:
    result = subprocess.run(_command(tmp_path, *extra, speed=speed, policy=policy),
                            capture_output=True, text=True, timeout=timeout_s,
                            env=dict(os.environ, MAVLINK20="1"))
    report_path = tmp_path / "report.json"
    assert report_path.is_file(), result.stdout + result.stderr
    return result.returncode, json.loads(report_path.read_text()), result.stdout


def _scenario(tmp_path: Path, **content: object) -> str:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(content))
    return str(path)


def _assert_landed(report: dict, stdout: str) -> None:
    assert report["success"], stdout
    assert report["failsafe"] is None
    assert report["touchdown_tilt_deg"] >= 60.0
    assert report["touchdown_speed"] <= 1.0
    assert report["distance_to_goal"] <= 0.4
    assert report["landed_by"] == "controller"


def _ticks_scheduled(report: dict) -> int:
    """Ticks run plus those a stall skipped: the ticks of a loop that kept up."""
    return report["ticks"] + report["skipped_ticks"]


def test_nominal_landing_of_the_shipped_policy(tmp_path):
    code, report, stdout = _fly(tmp_path, *RELAXED)
    assert code == 0, stdout
    _assert_landed(report, stdout)
    # the loop ran at the policy's 50 Hz of vehicle time (where the shared cores stalled it, it
    # skipped the ticks of the queued estimates)
    assert _ticks_scheduled(report) == pytest.approx(report["offboard_s"] / 0.02, rel=0.1)
    assert report["tick_ms_p50"] is not None and report["inference_us_p50"] > 0.0
    log = read_flight_log(tmp_path / "flight.mcap")
    for topic in (TOPICS.vehicle_odometry, TOPICS.actuator_motors_in, TOPICS.actuator_motors_out,
                  TOPICS.esc_status, TOPICS.tilt_angle, TOPICS.tilt_command, TOPICS.policy,
                  TOPICS.loop_timing, TOPICS.events):
        assert log.has(topic), topic
    observations = log.arrays(TOPICS.policy, "observation")
    assert observations.shape == (report["ticks"], 69)
    # What the policy saw is the logged ODOMETRY (NED) in ENU: goal (0, 0, 0) - position.
    # A policy step and its command share the send stamp; the command names its state's stamp.
    odometry = {m["timestamp"]: m["position"] for _, m in log.messages(TOPICS.vehicle_odometry)}
    state_of = {m["timestamp"]: m["timestamp_sample"]
                for _, m in log.messages(TOPICS.actuator_motors_in)}
    steps = log.messages(TOPICS.policy)
    for _, step in steps[::25]:
        north, east, down = odometry[state_of[step["timestamp"]]]
        assert np.allclose(step["observation"][:3], [-east, -north, down], atol=1e-4)
    # its action history (most recent first) holds the actions of the previous ticks
    actions = log.arrays(TOPICS.policy, "action")
    assert np.all(observations[0, 19:] == 0.0)  # reset history at the hand-over
    assert np.allclose(observations[1:, 19:24], actions[:-1], atol=1e-6)
    assert np.allclose(observations[2:, 24:29], actions[:-2], atol=1e-6)
    # atmo-sysid identifies the emulator's motor time constant (0.15 s), its command latency
    # (none by default: a command acts from the next physics step) and the estimate's latency
    # (ODOMETRY stamps against their arrival on the runtime's vehicle clock) from it
    result = subprocess.run([sys.executable, "-m", "atmo_deploy.sysid.cli", "fit",
                             str(tmp_path / "flight.mcap"), "-o", str(tmp_path / "sysid"),
                             "--no-plots"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    fitted = json.loads((tmp_path / "sysid" / "sysid.json").read_text())["parameters"]
    assert fitted["T_m"]["value"] == pytest.approx(0.15, rel=0.15)
    assert 0.0 < fitted["observation_latency"]["value"] < 0.05
    assert fitted["latency"]["value"] is not None, fitted["latency"]
    assert 0.0 <= fitted["latency"]["value"] < 0.01


def test_lands_with_10_percent_loss_and_10_ms_latency_both_ways(tmp_path):
    faults = {"loss": 0.1, "latency": 0.01}
    code, report, stdout = _fly(tmp_path, *RELAXED, "--scenario",
                                _scenario(tmp_path, telemetry=faults, commands=faults))
    assert code == 0, stdout
    _assert_landed(report, stdout)
    # the faults were in effect: about 10 % of the 100 Hz ODOMETRY never arrived
    stamps = read_flight_log(tmp_path / "flight.mcap").arrays(TOPICS.vehicle_odometry,
                                                              "timestamp") * 1e-6
    assert 80.0 < (len(stamps) - 1) / (stamps[-1] - stamps[0]) < 95.0


def test_telemetry_cut_fails_safe_within_150_ms_and_the_vehicle_lands_itself(tmp_path):
    truth = tmp_path / "truth.mcap"
    code, report, stdout = _fly(tmp_path, "--hil-log", str(truth), "--scenario", _scenario(
        tmp_path, telemetry_dropouts=[[CUT_START_S, CUT_END_S]]), speed=1.0)
    assert code == 1, stdout
    assert report["offboard_start_s"] is not None, stdout
    assert report["offboard_start_s"] < CUT_START_S, "the cut must fall in offboard"
    assert report["failsafe"].startswith("stale estimate"), stdout
    assert report["failsafe_latency_ms"] <= 150.0, stdout
    assert report["landed_by"] == "failsafe"
    log = read_flight_log(truth)
    events = log.messages(TOPICS.events)
    land = [m["timestamp"] * 1e-6 for _, m in events
            if m["kind"] == "mode" and "AUTO.LAND" in m["detail"]]
    assert land, events
    # the vehicle itself saw the Land command within 150 ms of vehicle time of the cut
    assert CUT_START_S < land[0] <= CUT_START_S + 0.150
    received = log.arrays(TOPICS.actuator_motors_in, "timestamp") * 1e-6
    assert np.all(received <= land[0])  # no policy command reached it after the failsafe
    truth_z = log.arrays(TOPICS.truth_vehicle_odometry, "position")[:, 2]
    assert truth_z[-1] > -0.3  # on the ground at the end (NED z of the base)
    assert any(m["kind"] == "landed" for _, m in events)


def test_sigint_in_offboard_fails_safe_then_disarms_once_landed(tmp_path):
    code, stdout = fly_until_offboard(_command(tmp_path, *RELAXED),
                                      dict(os.environ, MAVLINK20="1"),
                                      lambda process: process.send_signal(signal.SIGINT))
    assert code == 1, stdout
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["failsafe"] == "SIGINT received"
    assert report["landed_by"] == "failsafe"
    assert "disarmed: motors off" in stdout
    log = read_flight_log(tmp_path / "flight.mcap")
    kinds = [m["kind"] for _, m in log.messages(TOPICS.events)]
    assert "failsafe" in kinds


def test_a_stalled_runtime_acts_on_the_newest_estimate_and_still_lands(tmp_path):
    # SIGSTOP the runtime for 60 ms of wall time in offboard (120 ms of vehicle time at 2x:
    # about 12 ODOMETRY queue up on its socket), as a CPU stall of the companion computer would.
    # On waking it must fly the newest estimate, not the queued ones one by one.
    def stall(process: subprocess.Popen) -> None:
        time.sleep(0.2)
        process.send_signal(signal.SIGSTOP)
        time.sleep(0.06)
        process.send_signal(signal.SIGCONT)

    code, stdout = fly_until_offboard(_command(tmp_path, "--stale-limit-ms", "500"),
                                      dict(os.environ, MAVLINK20="1"), stall)
    assert code == 0, stdout
    report = json.loads((tmp_path / "report.json").read_text())
    _assert_landed(report, stdout)
    assert report["skipped_ticks"] >= 3, stdout
    assert "ticks skipped" in stdout
    # The stall is one gap in the ticks, not a burst of ticks on ever staler estimates (the
    # queued ones, 20 ms apart: ages of about 120, 100, 80, 60 ms); the tick after it acts on
    # the newest estimate. A tick the stop caught between receipt and send may be older.
    ages = read_flight_log(tmp_path / "flight.mcap").arrays(TOPICS.loop_timing, "state_age_ms")
    assert np.count_nonzero(ages > 50.0) <= 1, np.sort(ages)[-5:]


@pytest.mark.parametrize("model", ["policy.onnx", "policy.pt"])
def test_dry_run_runs_the_policy_on_live_telemetry_without_arming(tmp_path, model):
    truth = tmp_path / "truth.mcap"
    code, report, stdout = _fly(tmp_path, *RELAXED, "--dry-run", "--hil-log", str(truth),
                                policy=POLICY_DIR / model)
    assert code == 0, stdout
    assert report["dry_run"] and report["failsafe"] is None
    assert _ticks_scheduled(report) >= 0.9 * 3.0 / 0.02  # 3 s of vehicle time at 50 Hz
    assert report["inference_us_p50"] > 0.0
    log = read_flight_log(truth)
    assert not any(m["kind"] == "armed" for _, m in log.messages(TOPICS.events))
    assert not log.has(TOPICS.actuator_motors_in)


def test_lands_at_an_offset_goal_given_in_enu(tmp_path):
    code, report, stdout = _fly(tmp_path, *RELAXED, "--goal", "0.5,-0.3")
    assert code == 0, stdout
    _assert_landed(report, stdout)
    # independent of the runtime's own conversion: the logged NED odometry at the end is
    # 0.5 m east (ENU x = NED y) and 0.3 m south (ENU y = NED x) of the take-off point
    north, east, _ = read_flight_log(tmp_path / "flight.mcap").arrays(
        TOPICS.vehicle_odometry, "position")[-1]
    assert np.hypot(east - 0.5, north + 0.3) <= 0.4
