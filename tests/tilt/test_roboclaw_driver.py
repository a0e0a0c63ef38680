"""The RoboClaw driver (basicmicro, watchdog process) against the emulated controller on a pty."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from tilt_helpers import VEHICLE, BenchArm, degrees

from atmo_deploy.hil.devices.roboclaw import RoboClawFaults, crc16
from atmo_deploy.runtime.tilt.roboclaw import (
    RoboClawConfig,
    RoboClawError,
    RoboClawTilt,
    SoftLimits,
    duty_for_rate,
    parse_tilt_spec,
)

pytestmark = pytest.mark.realtime


def test_duty_mapping_is_the_papers():
    # int(127 |v|) of 127, capped at 126; v < 0 forward (positive duty), v > 0 backward
    assert duty_for_rate(-1.0) == 126 * 32767 // 127
    assert duty_for_rate(1.0) == -(126 * 32767 // 127)
    assert duty_for_rate(0.5) == -(63 * 32767 // 127)
    assert duty_for_rate(-0.25) == 31 * 32767 // 127
    assert duty_for_rate(0.004) == 0  # below one duty step
    assert duty_for_rate(0.0) == 0


def test_crc16_matches_the_manual_example():
    # CRC16-CCITT (0x1021, init 0) of "123456789" is 0x31C3 (XModem), as the manual's C code
    assert crc16(b"123456789") == 0x31C3


def test_soft_limits_sit_inside_the_map_and_the_travel():
    limits = SoftLimits.of(VEHICLE.tilt, 0.5)
    assert degrees(limits.flight_rad) == pytest.approx(1.3)  # map end 0.8 deg + 0.5
    assert degrees(limits.drive_rad) == pytest.approx(89.5)  # 90 deg - 0.5
    forward, backward = duty_for_rate(-1.0), duty_for_rate(1.0)
    assert not limits.allow(forward, math.radians(1.0))
    assert limits.allow(backward, math.radians(1.0))
    assert not limits.allow(backward, math.radians(89.6))
    assert limits.allow(forward, math.radians(89.6))
    # full rate (22.3 deg/s) looks 30 ms ahead: 0.67 deg; a slow approach goes closer
    assert not limits.allow(backward, math.radians(89.5 - 0.6))
    assert limits.allow(duty_for_rate(0.1), math.radians(89.5 - 0.6))


@pytest.mark.parametrize(("spec", "port", "baud"), [
    ("roboclaw:/dev/ttyACM1", "/dev/ttyACM1", 115200),
    ("roboclaw:/dev/atmo-tilt:38400", "/dev/atmo-tilt", 38400),
])
def test_tilt_spec(spec, port, baud):
    config = parse_tilt_spec(spec)
    assert (config.port, config.baud) == (port, baud)


@pytest.mark.parametrize(("spec", "message"), [
    ("roboclaw:/dev/ttyACM1:12345", "baud 12345 is not one the controller supports"),
    ("roboclaw", "expected roboclaw:PORT"),
    ("servo:/dev/ttyACM1", "expected roboclaw:PORT"),
])
def test_bad_tilt_spec(spec, message):
    with pytest.raises(RoboClawError, match=message):
        parse_tilt_spec(spec)


def test_missing_port_is_one_line():
    driver = RoboClawTilt(RoboClawConfig(port="/dev/ttyACM-absent"), VEHICLE.tilt)
    with pytest.raises(RoboClawError, match="port /dev/ttyACM-absent does not exist"):
        driver.start()


def test_wrong_baud_gets_no_answer():
    with BenchArm(baud=115200) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path, baud=38400), VEHICLE.tilt)
        with pytest.raises(RoboClawError, match=r"no RoboClaw answers on .* at 38400 baud"):
            driver.start()


def test_drives_reads_and_watchdog_stops_it():
    with BenchArm(tilt_rad=0.3) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        assert "Roboclaw" in driver.start()
        assert arm.device.state.serial_timeout_s == pytest.approx(0.2)
        assert arm.device.state.pins[1:3] == b"\x62\x62"  # S4, S5 Home(User), as the paper
        start, began = arm.angle_rad, time.perf_counter()
        for _ in range(50):  # 0.5 s toward drive at half rate
            driver.send_rate(0.5)
            last_command = time.perf_counter()
            time.sleep(0.01)
        reading = driver.reading()
        assert reading is not None and reading.duty == duty_for_rate(0.5)
        moved = arm.angle_rad - start
        expected = 0.5 * VEHICLE.tilt.rate_limit * (time.perf_counter() - began)
        assert moved == pytest.approx(expected, rel=0.3)
        assert abs(reading.angle_rad - arm.truth_at(reading.time_s)) < math.radians(0.3)
        deadline = last_command + 1.0
        while arm.device.state.duty != 0 and time.perf_counter() < deadline:
            time.sleep(0.002)
        stopped_after = arm.stops[-1][0] - last_command
        print(f"watchdog: last command -> motor stopped in {stopped_after * 1e3:.1f} ms")
        # 100 ms watchdog + up to one 10 ms poll; the upper bound leaves room for a loaded machine
        assert 0.099 < stopped_after < 0.3, stopped_after
        kinds = [e.kind for e in driver.drain_events()]
        assert kinds.count("watchdog") == 1 and "fault" not in kinds, kinds
        driver.close()


def test_soft_limit_stops_before_the_end():
    with BenchArm(tilt_rad=math.radians(80.0)) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        driver.start()
        for _ in range(120):  # full rate toward drive for 1.2 s: 27 deg asked, 10 deg left
            driver.send_rate(1.0)
            time.sleep(0.01)
        driver.close()
        # the drive soft limit is 89.5 deg, looked at 0.67 deg ahead at full rate; the switch 89.95
        assert 88.5 < degrees(arm.angle_rad) < 89.9
        assert "soft_limit" in [e.kind for e in driver.drain_events()]


def test_corrupted_bytes_are_retried_and_never_an_angle():
    faults = RoboClawFaults(corrupt_every=5)
    with BenchArm(tilt_rad=0.3, faults=faults) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        driver.start()
        worst = 0.0
        for step in range(150):
            driver.send_rate(0.8 if step < 100 else -0.8)
            time.sleep(0.01)
            reading = driver.reading()
            worst = max(worst, abs(reading.angle_rad - arm.truth_at(reading.time_s)))
        driver.close()
        events = driver.drain_events()
        assert arm.device.state.corrupted > 20
        assert driver.link_errors >= arm.device.state.corrupted // 2
        assert sum(e.kind == "link_error" for e in events) == driver.link_errors
        assert driver.fault() is None
        assert worst < math.radians(0.5), degrees(worst)


def test_encoder_stall_is_a_fault():
    faults = RoboClawFaults(encoder_stall_at_s=0.5)
    with BenchArm(tilt_rad=0.3, faults=faults) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        driver.start()
        time.sleep(0.6)  # the encoder stops counting at 0.5 s of the arm's clock
        for _ in range(60):
            driver.send_rate(0.6)
            time.sleep(0.01)
        assert driver.fault() is not None and "tilt encoder stalled" in driver.fault()
        assert arm.device.state.duty == 0
        driver.close()


def test_homing_finds_the_switch_and_zeroes_the_encoder():
    with BenchArm(tilt_rad=math.radians(80.0), homed=False) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        driver.start()
        assert degrees(driver.reading().angle_rad) == pytest.approx(90.0, abs=0.1)  # unhomed
        driver.home(timeout_s=5.0)
        assert degrees(arm.angle_rad) > 89.9
        reading = driver.reading()
        assert reading.counts == 0
        assert abs(reading.angle_rad - arm.angle_rad) < math.radians(0.1)
        for _ in range(100):  # back toward flight: the map now reads the truth
            driver.send_rate(-1.0)
            time.sleep(0.01)
        reading = driver.reading()
        # at full rate (22 deg/s) one 5 ms step of the bench arm is 0.11 deg
        assert abs(reading.angle_rad - arm.truth_at(reading.time_s)) < math.radians(0.6)
        driver.close()


RUNTIME = textwrap.dedent("""
    import sys, time
    from atmo_deploy.runtime.tilt.roboclaw import RoboClawConfig, RoboClawTilt
    from atmo_deploy.vehicle import default_vehicle
    driver = RoboClawTilt(RoboClawConfig(port=sys.argv[1]), default_vehicle().tilt)
    driver.start()
    print("driving", flush=True)
    while True:
        driver.send_rate(0.7)
        time.sleep(0.01)
""")


def test_sigkill_of_the_runtime_stops_the_motor_within_150_ms():
    with BenchArm(tilt_rad=0.3) as arm:
        runtime = subprocess.Popen([sys.executable, "-c", RUNTIME, arm.path],
                                   stdout=subprocess.PIPE, text=True)
        try:
            assert runtime.stdout.readline().strip() == "driving"
            time.sleep(0.3)
            assert arm.device.state.duty == duty_for_rate(0.7)
            killed = time.perf_counter()
            os.kill(runtime.pid, signal.SIGKILL)
            deadline = killed + 2.0
            while arm.device.state.duty != 0 and time.perf_counter() < deadline:
                time.sleep(0.001)
        finally:
            runtime.kill()
            runtime.wait()
        stop_time, line = arm.stops[-1]
        latency = stop_time - killed
        print(f"SIGKILL -> motor stopped in {latency * 1e3:.1f} ms ({line})")
        assert "duty command" in line  # the watchdog process saw the pipe close
        assert latency < 0.150


def test_controller_serial_timeout_stops_the_motor_when_the_watchdog_dies_too():
    with BenchArm(tilt_rad=0.3) as arm:
        driver = RoboClawTilt(RoboClawConfig(port=arm.path), VEHICLE.tilt)
        driver.start()
        for _ in range(20):
            driver.send_rate(0.7)
            time.sleep(0.01)
        assert arm.device.state.duty == duty_for_rate(0.7)
        killed = time.perf_counter()
        os.kill(driver._process.pid, signal.SIGKILL)  # the watchdog process itself
        deadline = killed + 2.0
        while arm.device.state.duty != 0 and time.perf_counter() < deadline:
            time.sleep(0.002)
        driver.close()
        stop_time, line = arm.stops[-1]
        latency = stop_time - killed
        print(f"watchdog SIGKILLed -> controller serial timeout stopped the motor in "
              f"{latency * 1e3:.0f} ms")
        assert "serial timeout" in line
        assert 0.15 < latency < 0.5  # the controller's 200 ms timeout, counted from its last byte


def test_fly_tilt_home_homes_then_returns_to_flight():
    import argparse

    from atmo_deploy.runtime.tilt.options import TiltSetup

    with BenchArm(tilt_rad=math.radians(80.0), homed=False) as arm:
        args = argparse.Namespace(tilt=f"roboclaw:{arm.path}", tilt_home=True)
        setup = TiltSetup.from_args(args)
        said: list[str] = []
        actuator = setup.open(VEHICLE, said.append)
        time.sleep(0.05)
        reading = actuator.tilt_angle()
        setup.close(said.append)
        assert any("homed" in line for line in said), said
        # held at the flight soft limit (1.3 deg, looking 0.67 deg ahead at full rate), short of
        # the mechanism's end at 0.8 deg
        assert 0.8 < degrees(arm.angle_rad) < 2.5
        # the arm may still be moving: the reading is held against the truth at its own stamp
        assert abs(reading.angle_rad - arm.truth_at(reading.received_s)) < math.radians(0.3)
