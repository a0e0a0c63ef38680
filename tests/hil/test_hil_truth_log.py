"""Hover against the real emulator with ``--log``; the MCAP it finalises on SIGTERM gives the
EKF's accuracy against ground truth and the ESC telemetry sysid needs."""

import math
import signal

import numpy as np
from hil_harness import HOLD_MODE, Client, running_emulator

from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.frames import quat_multiply
from atmo_deploy.vehicle import load_vehicle


def _angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    conjugate = q_a * np.array([1.0, -1.0, -1.0, -1.0])
    relative = quat_multiply(conjugate, q_b)
    return np.degrees(2 * np.arccos(np.clip(np.abs(relative[:, 0]), 0.0, 1.0)))


def test_ekf_within_2cm_1deg_in_hover_and_log_finalised_on_sigterm(tmp_path):
    log_path = tmp_path / "truth.mcap"
    with running_emulator("--log", str(log_path), "--seed", "11", speed=3.0) as hil:
        client = Client(hil.port)
        try:
            client.wait_ready()
            assert client.command(400, 1.0, math.nan) == 0
            assert client.command(22, *[math.nan] * 7) == 0
            client.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE, timeout=20)
            hover_start_us = client.vehicle_time_us + 1_000_000
            client.run_for_vehicle_time(5.0)
            hover_end_us = client.vehicle_time_us
        finally:
            client.close()
        hil.process.send_signal(signal.SIGTERM)
        assert hil.process.wait(timeout=15) == 0
        assert "stopped at vehicle time" in hil.output()

    log = read_flight_log(log_path)
    truth_t = log.arrays(TOPICS.truth_vehicle_odometry, "timestamp")
    est_t = log.arrays(TOPICS.vehicle_odometry, "timestamp")
    hover = (est_t >= hover_start_us) & (est_t <= hover_end_us)
    assert hover.sum() > 300
    index = np.searchsorted(truth_t, est_t[hover])
    assert np.array_equal(truth_t[index], est_t[hover])
    est_p = log.arrays(TOPICS.vehicle_odometry, "position")[hover]
    true_p = log.arrays(TOPICS.truth_vehicle_odometry, "position")[index]
    est_q = log.arrays(TOPICS.vehicle_odometry, "q")[hover]
    true_q = log.arrays(TOPICS.truth_vehicle_odometry, "q")[index]
    position_error = np.linalg.norm(est_p - true_p, axis=1)
    attitude_error = _angle_deg(est_q, true_q)
    assert position_error.max() < 0.02, position_error.max()
    assert attitude_error.max() < 1.0, attitude_error.max()
    assert np.all(true_p[:, 2] < -1.2)  # really hovering (NED z up is negative)

    # ESC RPM follows the documented model of the lagged thrust
    vehicle = load_vehicle(None)
    rpm = log.arrays(TOPICS.esc_status, "esc.esc_rpm")[:, :4]
    applied = log.arrays(TOPICS.actuator_motors_out, "control")[:, :4]
    assert rpm.shape[0] == applied.shape[0]
    hover_rpm = rpm[len(rpm) // 2:].mean(axis=0)
    hover_cmd = applied[len(applied) // 2:].mean(axis=0)
    expected = vehicle.rotors.max_rpm * np.sqrt(hover_cmd)
    np.testing.assert_allclose(hover_rpm, expected, rtol=0.02)
    # and it identifies the emulator's motor time constant: y[k] = y[k-1] + a (u[k] - y[k-1])
    lagged = (rpm / vehicle.rotors.max_rpm) ** 2
    step = lagged[1:] - lagged[:-1]
    drive = applied[1:] - lagged[:-1]
    alpha = float(np.sum(step * drive) / np.sum(drive * drive))
    time_constant = -vehicle.simulation.timestep / math.log(1.0 - alpha)
    assert abs(time_constant - vehicle.rotors.time_constant) < 0.005, time_constant
    assert len(log.arrays(TOPICS.sensor_combined, "timestamp")) > 250 * 8
    kinds = [fields["kind"] for _, fields in log.messages(TOPICS.events)]
    assert "armed" in kinds and "mode" in kinds
