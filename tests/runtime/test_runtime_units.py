"""Pieces of the runtime on hand-made inputs: tick schedule, vehicle clock, safety monitors,
report, flight-log recorder."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.px4.modes import FlightMode
from atmo_deploy.runtime.links import EscRpm, Heartbeat, Odometry, TiltFeedback
from atmo_deploy.runtime.links.mavlink import mavlink_device
from atmo_deploy.runtime.loop import TickSchedule
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.report import FlightReport, LoopStats
from atmo_deploy.runtime.safety import (
    SafetyLimits,
    check_command,
    check_envelope,
    check_heartbeat,
    check_stale,
    check_telemetry,
)
from atmo_deploy.runtime.telemetry import Telemetry, VehicleClock

LIMITS = SafetyLimits()


def _state(position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, 0.0), goal=(0.0, 0.0, 0.0)):
    return VehicleState(time_s=1.0, position_enu=np.array(position, dtype=float),
                        quat_enu_flu=np.array([1.0, 0.0, 0.0, 0.0]),
                        velocity_enu=np.array(velocity, dtype=float), rates_flu=np.zeros(3),
                        tilt_rad=0.0, goal_enu=np.array(goal, dtype=float))


def _odometry(time_us: int, received_s: float, position_ned=(0.0, 0.0, 0.0)) -> Odometry:
    return Odometry(time_us=time_us, position_ned=np.array(position_ned, dtype=float),
                    quat_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), velocity_ned=np.zeros(3),
                    rates_frd=np.zeros(3), received_s=received_s)


def test_tick_schedule_runs_every_second_sample_and_never_ticks_early_after_losses():
    schedule = TickSchedule(0.02)
    stamps = [k * 0.01 for k in range(12)]  # 100 Hz ODOMETRY
    ticks = [t for t in stamps if schedule.due(t)]
    assert np.allclose(ticks, [0.0, 0.02, 0.04, 0.06, 0.08, 0.10])
    schedule = TickSchedule(0.02)
    lossy = [0.0, 0.01, 0.03, 0.05, 0.06, 0.07, 0.08]  # 0.02 and 0.04 lost
    assert [t for t in lossy if schedule.due(t)] == [0.0, 0.03, 0.05, 0.07]


def test_would_tick_probes_a_batch_without_advancing_the_schedule():
    schedule = TickSchedule(0.02)
    assert schedule.due(0.0)  # next tick due at 0.02 s
    queued = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07]  # a stall: 70 ms of 100 Hz estimates
    assert schedule.would_tick(queued) == [1, 3, 5]  # 0.02, 0.04, 0.06 would each tick
    assert schedule.would_tick(queued) == [1, 3, 5]  # and nothing moved
    assert schedule.due(0.06)  # the runtime ticks on the last of them only
    assert not schedule.due(0.07)  # then the period holds from it
    assert schedule.would_tick([0.07]) == []


def test_vehicle_clock_estimates_speed_factor_and_extrapolates():
    clock = VehicleClock()
    assert clock.now(5.0) == 0.0 and not clock.synced
    for k in range(200):  # --speed 4: 10 ms of vehicle time every 2.5 ms of wall time
        wall = 100.0 + k * 0.0025
        delay = 0.0005 if k % 3 else 0.0001  # transport delay
        clock.observe(vehicle_s=k * 0.01, received_s=wall + delay)
    assert clock.rate == pytest.approx(4.0, rel=0.01)
    last_wall = 100.0 + 199 * 0.0025
    # 100 ms of wall time without messages = 400 ms of vehicle time
    assert clock.now(last_wall + 0.1) == pytest.approx(1.99 + 0.4, abs=0.005)


def test_telemetry_converts_ned_frd_to_enu_flu_and_measures_rate():
    telemetry = Telemetry(goal_enu=np.array([0.5, 0.0, 0.0]))
    assert telemetry.state() is None
    for k in range(101):
        telemetry.update(_odometry(k * 10_000, k * 0.01, position_ned=(1.0, 2.0, -1.25)))
    telemetry.update(TiltFeedback(time_us=1_000_000, angle_rad=0.1, received_s=1.0))
    state = telemetry.state()
    assert np.allclose(state.position_enu, [2.0, 1.0, 1.25])  # NED (1, 2, -1.25) -> ENU
    # facing north, level: body x (forward) = ENU y, body y (left) = west = -ENU x
    assert np.allclose(state.rotation_matrix, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert telemetry.odometry_rate_hz() == pytest.approx(100.0)
    assert state.tilt_rad == 0.1 and state.time_s == pytest.approx(1.0)


def test_pre_arm_checks_refuse_slow_telemetry_missing_tilt_and_bad_values():
    telemetry = Telemetry(goal_enu=np.zeros(3))
    for k in range(51):  # 40 Hz
        telemetry.update(_odometry(k * 25_000, k * 0.025))
    assert "40.0 Hz" in check_telemetry(telemetry, LIMITS, (0.0, 1.571))
    telemetry = Telemetry(goal_enu=np.zeros(3))
    for k in range(101):
        telemetry.update(_odometry(k * 10_000, k * 0.01))
    assert "tilt" in check_telemetry(telemetry, LIMITS, (0.0, 1.571))
    telemetry.update(TiltFeedback(time_us=1_000_000, angle_rad=0.0, received_s=1.0))
    assert check_telemetry(telemetry, LIMITS, (0.0, 1.571)) is None
    telemetry.update(_odometry(1_010_000, 1.01, position_ned=(0.0, 0.0, math.nan)))
    assert "NaN" in check_telemetry(telemetry, LIMITS, (0.0, 1.571))


def test_stale_estimate_fires_after_100_ms_of_vehicle_time():
    telemetry = Telemetry(goal_enu=np.zeros(3))
    for k in range(100):  # --speed 2: 10 ms of vehicle time every 5 ms of wall time
        telemetry.update(_odometry(2_000_000 + k * 10_000, 50.0 + k * 0.005))
    last = 50.0 + 99 * 0.005
    assert telemetry.clock.rate == pytest.approx(2.0, rel=0.01)
    assert check_stale(telemetry, LIMITS, last + 0.049) is None  # 98 ms of vehicle time
    assert "102 ms" in check_stale(telemetry, LIMITS, last + 0.051)


def test_heartbeat_loss_fires_after_the_timeout():
    telemetry = Telemetry(goal_enu=np.zeros(3))
    assert check_heartbeat(telemetry, LIMITS, 10.0) is None  # none seen yet: connect handles it
    telemetry.update(Heartbeat(armed=True, mode=FlightMode.OFFBOARD, received_s=10.0))
    assert telemetry.status.mode is FlightMode.OFFBOARD and telemetry.status.armed
    assert check_heartbeat(telemetry, LIMITS, 12.9) is None
    assert "heartbeat lost" in check_heartbeat(telemetry, LIMITS, 13.1)


@pytest.mark.parametrize(("position", "velocity", "word"), [
    ((1.6, 0.0, 1.0), (0.0, 0.0, 0.0), "from the goal"),
    ((0.0, 0.0, 1.0), (1.5, 0.0, -1.5), "speed"),
    ((0.0, 0.0, 3.1), (0.0, 0.0, 0.0), "height"),
    ((math.nan, 0.0, 1.0), (0.0, 0.0, 0.0), "NaN"),
])
def test_envelope_monitor(position, velocity, word):
    assert check_envelope(_state(position=(0.5, 0.5, 2.9)), LIMITS) is None
    assert word in check_envelope(_state(position=position, velocity=velocity), LIMITS)


@pytest.mark.parametrize("command", [
    Command(motors=np.array([0.5, 0.5, math.nan, 0.5]), tilt_rate=0.0),
    Command(motors=np.array([0.5, 0.5, 0.5, 1.2]), tilt_rate=0.0),
    Command(motors=np.array([0.5, 0.5, 0.5, 0.5]), tilt_rate=math.inf),
    Command(motors=np.array([0.5, 0.5, 0.5]), tilt_rate=0.0),
])
def test_bad_controller_output_is_caught(command):
    assert check_command(Command(motors=np.full(4, 0.5), tilt_rate=-1.0)) is None
    assert "bad controller output" in check_command(command)


def test_flight_mode_custom_mode_encoding_matches_px4():
    assert FlightMode.OFFBOARD.custom_mode == 393216
    assert FlightMode.LAND.custom_mode == 100925440
    assert FlightMode.HOLD.custom_mode == 50593792
    assert FlightMode.from_custom_mode(196608) is FlightMode.POSCTL


def test_connection_urls():
    assert mavlink_device("udpin://0.0.0.0:14540") == ("udpin:0.0.0.0:14540", 0)
    assert mavlink_device("serial:///dev/ttyUSB0:921600") == ("/dev/ttyUSB0", 921600)
    with pytest.raises(Exception, match="scheme"):
        mavlink_device("bogus://x:1")


def test_report_json_has_the_issue_keys(tmp_path):
    report = FlightReport(success=True, touchdown_tilt_deg=65.0, touchdown_speed=0.4,
                          distance_to_goal=0.1, offboard_s=5.0)
    stats = LoopStats()
    for k in range(100):
        stats.add(tick_ms=0.1 + k * 0.001, inference_us=30.0, state_age_ms=20.0)
    report.add_loop_stats(stats)
    report.write(tmp_path / "r.json")
    data = json.loads((tmp_path / "r.json").read_text())
    for key in ("success", "touchdown_tilt_deg", "touchdown_speed", "distance_to_goal",
                "offboard_s", "failsafe", "tick_ms_p50", "tick_ms_p99", "inference_us_p50"):
        assert key in data
    assert data["tick_ms_p50"] == pytest.approx(0.1495, abs=1e-3)
    assert data["failsafe"] is None and data["ticks"] == 100


def test_recorder_writes_a_log_the_flightlog_reader_reads(tmp_path):
    recorder = FlightRecorder(tmp_path / "f.mcap")
    recorder.link_event(_odometry(0, 0.0), 0.0)  # stamp 0 = unset in PX4: not logged
    for k in range(1, 11):
        recorder.link_event(_odometry(k * 10_000, k * 0.01, (0.0, 0.0, -1.0)), k * 0.01)
        recorder.link_event(EscRpm(time_us=k * 10_000, rpm=np.full(4, 6000.0 + k),
                                   received_s=0.0), k * 0.01)
        recorder.command(k * 0.01 + 0.001, k * 0.01, np.full(4, 0.5), 0.25)
        recorder.timing(k * 0.01 + 0.001, 1.0, 30.0, 0.2)
    recorder.event(0.1, "failsafe", "stale estimate: no ODOMETRY for 101 ms")
    recorder.close()
    log = read_flight_log(tmp_path / "f.mcap")
    assert np.allclose(log.arrays(TOPICS.vehicle_odometry, "position")[:, 2], -1.0)
    assert log.arrays(TOPICS.vehicle_odometry, "timestamp")[0] == 10_000
    assert log.arrays(TOPICS.esc_status, "esc.esc_rpm")[3, 0] == 6004
    motors = log.arrays(TOPICS.actuator_motors_in, "control")
    assert np.allclose(motors[:, :4], 0.5) and np.all(np.isnan(motors[:, 4:]))
    assert np.allclose(log.arrays(TOPICS.tilt_command, "rate"), 0.25)
    events = log.messages(TOPICS.events)
    assert events[0][1]["kind"] == "failsafe"


def test_contact_from_the_model_geometry_height_and_vertical_speed():
    from atmo_deploy.runtime.contact import ContactEstimator
    from atmo_deploy.vehicle import load_vehicle

    contact = ContactEstimator(load_vehicle(None))

    def clearance(z: float, tilt: float, vz: float = -0.5):
        state = VehicleState(time_s=0.0, position_enu=np.array([0.0, 0.0, z]),
                             quat_enu_flu=np.array([1.0, 0.0, 0.0, 0.0]),
                             velocity_enu=np.array([0.0, 0.0, vz]), rates_flu=np.zeros(3),
                             tilt_rad=tilt)
        return contact.clearance(state)

    high = clearance(1.0, 0.0)
    assert not high.wheel_contact and not high.base_contact
    # level, arms at 0: the base box hangs lowest (a belly landing)
    low_flat = clearance(0.08, 0.0)
    assert low_flat.base_contact and not low_flat.wheel_contact
    # arms at 90 deg the wheels reach below the base: wheel contact first
    low_drive = clearance(0.2, math.pi / 2)
    assert low_drive.wheel_contact and not low_drive.base_contact
    # 4 cm above the ground: touching only when not moving vertically (resting)
    hover = clearance(0.22, 1.05)
    assert 0.0 < hover.wheel_m < 0.05
    assert not hover.wheel_contact and clearance(0.22, 1.05, vz=0.0).wheel_contact
