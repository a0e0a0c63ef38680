"""Safety monitors in real flights over UDP against the scripted PX4 stand-in (a separate
process): heartbeat loss, bad controller output, leaving the envelope, pre-arm refusals.

Each failsafe must: be the report's cause, be logged as a ``failsafe`` event, stop the
actuator stream at once (no command logged after it) and command Land.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
from runtime_helpers import LandingPD

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.errors import AtmoError
from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.px4.modes import FlightMode
from atmo_deploy.runtime.links.mavlink import MavlinkLink
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.report import FlightReport
from atmo_deploy.runtime.safety import SafetyLimits
from atmo_deploy.runtime.sequence import FlightSequence, FlyConfig
from atmo_deploy.vehicle import load_vehicle

pytestmark = pytest.mark.realtime

VEHICLE = load_vehicle(None)
#: Vehicle seconds per wall second of the stand-in: 100 ms of vehicle time (the stale-estimate
#: limit) must stay well above a scheduling hiccup of this shared 2-core machine.
FAKE_SPEED = 2.0


class FailsAfter:
    """A LandingPD that, from its ``n``-th tick on, returns NaN motors or raises (as
    RLController does on a non-finite network output)."""

    name = "fails-after"

    def __init__(self, n: int, how: str) -> None:
        self.inner, self.n, self.how, self.ticks = LandingPD(VEHICLE), n, how, 0
        self.control_period = self.inner.control_period

    def reset(self) -> None:
        self.ticks = 0

    def act(self, state: VehicleState) -> Command:
        self.ticks += 1
        command = self.inner.act(state)
        if self.ticks >= self.n and self.how == "raise":
            raise AtmoError("policy output is not finite")
        if self.ticks >= self.n:
            return Command(motors=np.array([0.5, math.nan, 0.5, 0.5]), tilt_rate=0.0)
        return command


def _fly(port: int, controller, tmp_path, **config) -> tuple[FlightReport, object]:
    # The stale-estimate rule is flown against the emulator (test_runtime_flight_e2e); here a
    # stall of the stand-in process on the loaded machine must not pre-empt the rule tested.
    config.setdefault("limits", SafetyLimits(stale_estimate_s=0.5))
    link = MavlinkLink(f"udpin://127.0.0.1:{port}")
    recorder = FlightRecorder(tmp_path / "flight.mcap")
    try:
        report = FlightSequence(link, controller, VEHICLE, FlyConfig(**config), recorder,
                                say=print).run()
    finally:
        recorder.close()
        link.close()
    return report, read_flight_log(tmp_path / "flight.mcap")


def _assert_failsafe_stopped_stream(log, word: str, mode: str = "LAND") -> None:
    events = [(t, m) for t, m in log.messages(TOPICS.events) if m["kind"] == "failsafe"]
    assert len(events) == 1 and word in events[0][1]["detail"]
    failsafe_us = events[0][1]["timestamp"]
    sent = log.arrays(TOPICS.actuator_motors_in, "timestamp")
    assert len(sent) > 0 and np.all(sent <= failsafe_us)
    phases = [m["detail"] for _, m in log.messages(TOPICS.events) if m["kind"] == "phase"]
    assert f"failsafe: commanded {mode}" in phases


def test_heartbeat_loss_in_offboard_fails_safe_and_lands(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED, heartbeat_until=8.0)  # offboard starts at about 5 s
    report, log = _fly(port, LandingPD(VEHICLE), tmp_path,
                       limits=SafetyLimits(heartbeat_timeout_s=1.5, stale_estimate_s=0.5))
    assert report.failsafe is not None and "heartbeat lost" in report.failsafe
    assert report.offboard_s > 1.0 and report.landed_by == "failsafe"
    _assert_failsafe_stopped_stream(log, "heartbeat lost")


@pytest.mark.parametrize(("how", "cause", "mode"), [
    ("nan", "bad controller output: motors", FlightMode.LAND),
    ("raise", "controller failed: policy output", FlightMode.HOLD),
])
def test_bad_controller_output_fails_safe_without_sending_it(fake_px4, tmp_path, how, cause,
                                                             mode):
    port = fake_px4(speed=FAKE_SPEED)
    report, log = _fly(port, FailsAfter(10, how), tmp_path, failsafe_mode=mode)
    assert report.failsafe is not None and report.failsafe.startswith(cause), report.failsafe
    assert report.ticks == 9
    # Land: the vehicle lands and the runtime disarms; Hold: it is left hovering for the pilot
    assert report.landed_by == ("failsafe" if mode is FlightMode.LAND else None)
    _assert_failsafe_stopped_stream(log, cause, mode.name)


def test_a_vehicle_that_disarms_before_its_landed_state_counts_as_landed(fake_px4, tmp_path):
    # the HEARTBEAT says disarmed 1 s of vehicle time before EXTENDED_SYS_STATE says ON_GROUND
    port = fake_px4(speed=FAKE_SPEED, landed_state_lag=1.0)
    report, log = _fly(port, FailsAfter(10, "nan"), tmp_path)
    assert report.failsafe is not None and report.failsafe.startswith("bad controller output")
    assert report.landed_by == "failsafe"
    _assert_failsafe_stopped_stream(log, "bad controller output")


def test_sigterm_in_offboard_fails_safe_lands_and_disarms(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED, boot_time=3600.0)  # a vehicle up for an hour
    timer = threading.Timer(4.5, os.kill, (os.getpid(), signal.SIGTERM))  # offboard by then
    timer.start()
    try:
        report, log = _fly(port, LandingPD(VEHICLE), tmp_path)
    finally:
        timer.cancel()
    assert report.failsafe == "SIGTERM received"
    assert report.offboard_s > 0.0 and report.landed_by == "failsafe"
    _assert_failsafe_stopped_stream(log, "SIGTERM")
    assert np.all(np.isfinite(log.arrays(TOPICS.actuator_motors_in, "control")[:, :4]))


def test_leaving_the_envelope_fails_safe(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED, offboard_drift=2.5)  # runs away north in offboard
    report, log = _fly(port, LandingPD(VEHICLE), tmp_path)
    assert report.failsafe == "envelope: speed 2.50 m/s (limit 2.0 m/s)"
    assert report.ticks <= 2  # caught at the first ticks of the runaway
    _assert_failsafe_stopped_stream(log, "envelope")


def test_pilot_hand_over_switch_off_in_offboard_fails_safe(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED, rc_handover_off_at=6.5)  # offboard from about 4.5 s
    report, log = _fly(port, LandingPD(VEHICLE), tmp_path)
    assert report.failsafe == "RC hand-over switch (channel 9) is off (1094 us)"
    assert report.offboard_s > 1.0 and report.landed_by == "failsafe"
    _assert_failsafe_stopped_stream(log, "RC hand-over switch")


def test_a_goal_outside_the_envelope_is_refused_before_arming(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED)
    with pytest.raises(AtmoError, match=r"refusing to arm: the goal is 1.60 m from the vehicle"):
        _fly(port, LandingPD(VEHICLE), tmp_path, goal_xy_enu=(1.6, 0.0))


def test_slow_odometry_is_refused_before_arming(fake_px4, tmp_path):
    port = fake_px4(speed=FAKE_SPEED, odometry_hz=30.0)
    refusal = r"refusing to arm: ODOMETRY arrives at [23]\d\.\d Hz of vehicle time"
    with pytest.raises(AtmoError, match=refusal):
        _fly(port, LandingPD(VEHICLE), tmp_path)
    log = read_flight_log(tmp_path / "flight.mcap")
    assert not log.has(TOPICS.actuator_motors_in)  # nothing was ever commanded


@pytest.mark.parametrize(("key", "value", "word"), [("layout", "atmo-obs-v0", "atmo-obs-v0"),
                                                   ("control_period", 0.01, "0.01 s")])
def test_cli_refuses_a_policy_that_does_not_match_in_one_line(untrained_bundle, tmp_path, key,
                                                              value, word):
    bad = tmp_path / "bad"
    bad.mkdir()
    meta = json.loads((untrained_bundle / "policy.json").read_text())
    meta[key] = value
    (bad / "policy.json").write_text(json.dumps(meta))
    (bad / "policy.onnx").write_bytes((untrained_bundle / "policy.onnx").read_bytes())
    result = subprocess.run(
        [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--policy",
         str(bad / "policy.onnx"), "--connect", "udpin://127.0.0.1:9"],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("atmo-deploy: error: ")
    assert word in lines[0]
