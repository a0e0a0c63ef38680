"""End to end over uXRCE-DDS: `atmo-deploy fly --link dds` against `atmo-hil serve --dds`.

Separate processes on loopback (the project's Cyclone DDS configuration: 127.0.0.1, no
multicast): this test, the runtime and the emulator. The flights whose landing is judged run in
real time, the others at twice real time, with the 300 ms stale-estimate limit of the MAVLink
flights (a shared 2-core machine); the telemetry cut flies with the default 100 ms.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from conftest import POLICY, loopback_env
from flight_process import fly_until_offboard

from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.px4 import topics as px4_topics
from atmo_deploy.px4.dds import DdsNode, loopback_config, qos_set
from atmo_deploy.runtime.links.dds import DdsLink

RELAXED = ("--stale-limit-ms", "300")
CUT_START_S, CUT_END_S = 8.0, 11.0

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not POLICY.is_file(), reason=f"no shipped policy at {POLICY}"),
]


def _command(tmp_path: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--link", "dds",
            "--policy", str(POLICY), "--log", str(tmp_path / "flight.mcap"),
            "--report", str(tmp_path / "report.json"), *extra]


def _fly(tmp_path: Path, *extra: str, timeout_s: float = 120.0) -> tuple[int, dict, str]:
    result = subprocess.run(_command(tmp_path, *extra), capture_output=True, text=True,
                            timeout=timeout_s, env=loopback_env())
    output = result.stdout + result.stderr
    report_path = tmp_path / "report.json"
    assert report_path.is_file(), output
    return result.returncode, json.loads(report_path.read_text()), output


def _assert_landed(report: dict, output: str) -> None:
    assert report["success"], output
    assert report["failsafe"] is None, output
    assert report["touchdown_tilt_deg"] >= 60.0
    assert report["touchdown_speed"] <= 1.0
    assert report["landed_by"] == "controller"


def test_nominal_landing_over_dds_logs_and_fits_like_mavlink(tmp_path):
    # real time: the link's actuator-stall watchdog counts wall time (250 ms), and at 2x a
    # 200 ms stall of this loaded machine held the motors for 0.5 s of vehicle time once
    code, report, output = _fly(tmp_path, "--sim", *RELAXED)
    assert code == 0, output
    _assert_landed(report, output)
    assert "PX4 release 1.18 found" in output  # --px4 auto against the newest release
    log = read_flight_log(tmp_path / "flight.mcap")
    for topic in (TOPICS.vehicle_odometry, TOPICS.actuator_motors_in, TOPICS.actuator_motors_out,
                  TOPICS.esc_status, TOPICS.tilt_angle, TOPICS.tilt_command, TOPICS.policy):
        assert log.has(topic), topic
    assert len(log.arrays(TOPICS.vehicle_odometry, "position")) > 500
    result = subprocess.run([sys.executable, "-m", "atmo_deploy.sysid.cli", "fit",
                             str(tmp_path / "flight.mcap"), "-o", str(tmp_path / "sysid"),
                             "--no-plots"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    fitted = json.loads((tmp_path / "sysid" / "sysid.json").read_text())["parameters"]
    assert fitted["T_m"]["value"] == pytest.approx(0.15, rel=0.15)


def test_mpc_lands_over_dds(tmp_path):
    # real time, as the MAVLink MPC flight: the solver is the heaviest controller
    _, report, output = _fly(tmp_path, "--sim", *RELAXED, "--controller", "mpc")
    assert report["failsafe"] is None and report["landed_by"] == "controller", output
    assert report["touchdown_speed"] <= 1.0
    assert report["touchdown_tilt_deg"] >= 55.0  # the MPC's bar, as over MAVLink


def test_telemetry_cut_fails_safe_and_the_vehicle_lands(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"telemetry_dropouts": [[CUT_START_S, CUT_END_S]]}))
    truth = tmp_path / "truth.mcap"
    code, report, output = _fly(tmp_path, "--sim", "--scenario", str(scenario),
                                "--hil-log", str(truth))
    assert code == 1, output
    assert report["offboard_start_s"] is not None and report["offboard_start_s"] < CUT_START_S
    assert report["failsafe"].startswith("stale estimate"), output
    assert report["failsafe_latency_ms"] <= 150.0, output
    assert report["landed_by"] == "failsafe", output
    events = read_flight_log(truth).messages(TOPICS.events)
    assert any(m["kind"] == "mode" and "AUTO.LAND" in m["detail"] for _, m in events)
    # the runtime stopped the motors (NaN) before Land: the last command it logged is the stop
    commands = read_flight_log(tmp_path / "flight.mcap").messages(TOPICS.actuator_motors_in)
    failsafe_us = next(m["timestamp"] for _, m in read_flight_log(
        tmp_path / "flight.mcap").messages(TOPICS.events) if m["kind"] == "failsafe")
    assert all(m["timestamp"] <= failsafe_us for _, m in commands)


def test_offboard_mode_loss_on_the_vehicle_starts_its_failsafe_and_it_lands(dds_emulator,
                                                                         tmp_path):
    # the hand-over comes at about 5.6 s of vehicle time, the policy lands about 3 s later;
    # with COM_OF_LOSS_T 0.5 s the vehicle's failsafe engages at 7 s, in the policy's flight
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"params": {"COM_OF_LOSS_T": 0.5}}))
    domain = dds_emulator("1.18", 1.0, "--dds-offboard-mode-lost-at", "6.5",
                          "--scenario", str(scenario))  # real time: 300 ms of wall time
    code, report, output = _fly(tmp_path, "--dds-domain", str(domain), *RELAXED)
    assert code == 1, output
    assert report["offboard_start_s"] is not None and report["offboard_start_s"] < 6.5, output
    assert "left offboard" in report["failsafe"], output  # the vehicle's own failsafe: Land
    assert report["landed_by"] == "failsafe", output
    assert "disarmed: motors off" in output


def test_sigint_in_offboard_lands_and_disarms(tmp_path):
    code, output = fly_until_offboard(_command(tmp_path, "--sim", "--speed", "2", *RELAXED),
                                      loopback_env(),
                                      lambda process: process.send_signal(signal.SIGINT))
    assert code == 1, output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["failsafe"] == "SIGINT received"
    assert report["landed_by"] == "failsafe"
    assert "disarmed: motors off" in output


@pytest.mark.parametrize("release", ["1.15", "1.16", "1.18"])
def test_each_release_named_and_discovered(dds_emulator, tmp_path, release):
    """Per release (topic names and layouts differ): `auto` finds it, and a dry run with
    --px4 naming it runs the policy on that release's live telemetry."""
    domain = dds_emulator(release, 2.0)
    link = DdsLink(domain=domain, px4="auto", config=loopback_config(), say=print)
    try:
        assert link.release == release
    finally:
        link.close()
    # meanwhile a stranger publishes garbage on the odometry topic: counted and dropped
    stranger = DdsNode(domain, loopback_config())
    junk = stranger.writer(px4_topics.VEHICLE_ODOMETRY, release, None,
                           qos_set().px4_out_writer)
    stop = threading.Event()

    def spam() -> None:
        while not stop.wait(0.05):
            junk.write_raw(b"\x00\x01\x00\x00" + bytes(range(200)))

    thread = threading.Thread(target=spam, daemon=True)
    thread.start()
    try:
        code, report, output = _fly(tmp_path, "--dds-domain", str(domain), "--px4", release,
                                    "--dry-run", *RELAXED)
    finally:
        stop.set()
        thread.join()
        stranger.close()
    assert code == 0, output
    assert report["dry_run"] and report["failsafe"] is None, output
    assert report["ticks"] >= 0.7 * 3.0 / 0.02, output  # 3 s at 50 Hz, on a loaded machine
    assert report["rejected_messages"]["bad DDS samples"] > 10, output


def test_release_mismatch_refused_in_one_line(dds_emulator, tmp_path):
    domain = dds_emulator("1.18", 2.0)
    started = time.monotonic()
    result = subprocess.run(_command(tmp_path, "--dds-domain", str(domain), "--px4", "1.15"),
                            capture_output=True, text=True, timeout=60, env=loopback_env())
    assert result.returncode == 2, result.stdout + result.stderr
    line = result.stderr.strip()
    assert "\n" not in line and line.startswith("atmo-deploy: error:"), result.stderr
    assert "--px4 1.15 does not match" in line and "vehicle_status_v4" in line, line
    assert time.monotonic() - started < 30.0


def test_missing_cyclonedds_is_one_line_naming_the_package(tmp_path):
    code = ("import sys; sys.modules['cyclonedds'] = None; "
            "from atmo_deploy.runtime.cli import main; "
            f"sys.exit(main(['fly', '--link', 'dds', '--policy', {str(POLICY)!r}, '--log', "
            f"{str(tmp_path / 'f.mcap')!r}]))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert "cyclonedds" in result.stderr and result.stderr.startswith("atmo-deploy: error:")
