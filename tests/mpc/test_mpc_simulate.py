"""The single-episode MuJoCo harness: delay, pushes, degraded rotors, motor lag, touchdown."""

from __future__ import annotations

import numpy as np
import pytest

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.frames import euler_zyx_to_quat, frd_to_flu, quat_multiply, quat_to_matrix
from atmo_deploy.mpc import PredictionModel, mpc_state
from atmo_deploy.simulate import InitialState, ObservationNoise, Push, fly_episode
from atmo_deploy.vehicle import load_model, load_vehicle, static_hover_trim

G = 9.81


class _Constant:
    """Commands fixed motors and tilt rate; records the states it is handed."""

    name = "constant"
    control_period = 0.02

    def __init__(self, motors: np.ndarray, tilt_rate: float = 0.0) -> None:
        self.motors, self.tilt_rate = np.asarray(motors, dtype=float), tilt_rate
        self.seen: list[VehicleState] = []

    def reset(self) -> None:
        self.seen = []

    def act(self, state: VehicleState) -> Command:
        self.seen.append(state)
        return Command(motors=self.motors, tilt_rate=self.tilt_rate)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


@pytest.fixture(scope="module")
def trim(vehicle):
    return static_hover_trim(load_model(vehicle), 0.0)


@pytest.mark.parametrize("delay_s", [0.0, 0.02, 0.04])
def test_controller_sees_the_state_delayed(vehicle, trim, delay_s):
    controller = _Constant(trim * 0.9)
    result = fly_episode(controller, vehicle, duration_s=0.3, observation_delay_s=delay_s)
    assert len(result.time_s) == 15
    np.testing.assert_allclose(np.diff(result.time_s), 0.02)
    lag = round(delay_s / 0.02)
    for tick, seen in enumerate(controller.seen):
        source = max(tick - lag, 0)
        assert seen.time_s == pytest.approx(result.time_s[source])
        np.testing.assert_allclose(seen.position_enu, result.position_enu[source])
        np.testing.assert_allclose(seen.velocity_enu, result.velocity_enu[source])
    assert result.velocity_enu[-1, 2] < -0.1  # 90 % of hover thrust: it sinks


def test_push_is_a_body_fixed_force(vehicle):
    """Motors off, nose north (ENU yaw 90 deg): a 10 N push along body x for 0.1 s adds
    1 N s / 5.488 kg = 0.182 m/s northwards (ENU y)."""
    start = InitialState(position_enu=(0.0, 0.0, 20.0),
                         quat_enu_flu=tuple(euler_zyx_to_quat(0.0, 0.0, np.pi / 2)),
                         motor_command=(0.0, 0.0, 0.0, 0.0))
    push = Push(force_flu=(10.0, 0.0, 0.0), start_s=0.2, duration_s=0.1)
    result = fly_episode(_Constant(np.zeros(4)), vehicle, initial_state=start, duration_s=0.5,
                         push=push)
    # The push acts at the base COM, off the composite COM: compare the composite COM's velocity.
    _, com_frd, _ = PredictionModel(vehicle, 0.1).composite(0.0)
    com = frd_to_flu(com_frd)
    velocity = result.velocity_enu + np.einsum(
        "tij,tj->ti", quat_to_matrix(result.quat_enu_flu), np.cross(result.rates_flu, com))
    before, after = velocity[10], velocity[-1]  # t = 0.2 s and 0.48 s
    assert after[1] - before[1] == pytest.approx(1.0 / vehicle.total_mass, rel=0.01)
    assert abs(after[0] - before[0]) < 0.002
    assert result.velocity_enu[-1, 2] == pytest.approx(-G * 0.48, rel=0.01)  # free fall


def test_rotor_efficiency_scales_thrust(vehicle, trim):
    start = InitialState(motor_command=tuple(trim))  # the nominal trim, settled
    result = fly_episode(_Constant(trim), vehicle, initial_state=start, duration_s=0.52,
                         rotor_efficiency=(0.8, 0.8, 0.8, 0.8))
    assert result.velocity_enu[-1, 2] == pytest.approx(-0.2 * G * 0.5, rel=0.03)
    nominal = fly_episode(_Constant(trim), vehicle, duration_s=0.52)
    assert abs(nominal.velocity_enu[-1, 2]) < 0.02


@pytest.mark.parametrize("time_constant", [0.05, 0.3])
def test_motor_time_constant_sets_the_thrust_lag(vehicle, trim, time_constant):
    """Motors from 0 to twice the hover trim: v(t) = 2 g (t - T (1 - e^(-t/T))) - g t."""
    start = InitialState(position_enu=(0.0, 0.0, 5.0), motor_command=(0.0, 0.0, 0.0, 0.0))
    result = fly_episode(_Constant(2 * trim), vehicle, initial_state=start, duration_s=0.52,
                         motor_time_constant=time_constant)
    t = result.time_s[-1]
    expected = 2 * G * (t - time_constant * (1 - np.exp(-t / time_constant))) - G * t
    assert result.velocity_enu[-1, 2] == pytest.approx(expected, abs=0.05)


def test_wheel_touchdown_is_recorded(vehicle):
    """Motors off at 60 deg tilt from 0.5 m: the wheels land at the free-fall speed."""
    tilt = np.radians(60.0)
    start = InitialState(position_enu=(0.1, 0.0, 0.5), tilt_rad=tilt,
                         motor_command=(0.0, 0.0, 0.0, 0.0))
    result = fly_episode(_Constant(np.zeros(4)), vehicle, initial_state=start, duration_s=1.0)
    outcome = result.outcome
    assert outcome.touched_down[0] and not outcome.belly_landing[0]
    state = mpc_state(VehicleState(time_s=0.0, position_enu=np.array(start.position_enu),
                                   quat_enu_flu=np.array(start.quat_enu_flu),
                                   velocity_enu=np.zeros(3), rates_flu=np.zeros(3),
                                   tilt_rad=tilt))
    drop = PredictionModel(vehicle, 0.1).wheel_clearance(state, tilt)
    assert outcome.touchdown_time_s[0] == pytest.approx(np.sqrt(2 * drop / G), abs=0.021)
    assert outcome.touchdown_speed[0] == pytest.approx(np.sqrt(2 * G * drop), abs=0.2)
    assert outcome.touchdown_distance[0] == pytest.approx(0.1, abs=0.01)
    assert np.degrees(outcome.touchdown_tilt_rad[0]) == pytest.approx(60.0, abs=0.5)


def test_belly_landing_is_recorded(vehicle):
    start = InitialState(position_enu=(0.0, 0.0, 0.4), motor_command=(0.0, 0.0, 0.0, 0.0))
    result = fly_episode(_Constant(np.zeros(4)), vehicle, initial_state=start, duration_s=0.6)
    assert result.outcome.belly_landing[0] and not result.outcome.success[0]


def test_observation_noise_is_bounded_and_seeded(vehicle, trim):
    noise = ObservationNoise()
    seen_positions = []
    for seed in (1, 1, 2):
        controller = _Constant(trim)
        result = fly_episode(controller, vehicle, duration_s=0.2, observation_delay_s=0.0,
                             observation_noise=noise, seed=seed)
        seen = controller.seen
        position = np.array([s.position_enu for s in seen]) - result.position_enu
        velocity = np.array([s.velocity_enu for s in seen]) - result.velocity_enu
        rates = np.array([s.rates_flu for s in seen]) - result.rates_flu
        tilt = np.array([s.tilt_rad for s in seen]) - result.tilt_rad
        conjugate = result.quat_enu_flu * np.array([1.0, -1.0, -1.0, -1.0])
        relative = quat_multiply(conjugate, np.array([s.quat_enu_flu for s in seen]))
        angle = 2 * np.arccos(np.clip(np.abs(relative[:, 0]), 0.0, 1.0))
        for error, scale in ((position, noise.position_m), (velocity, noise.velocity_m_s),
                             (rates, noise.rates_rad_s), (tilt, noise.tilt_rad),
                             (angle, np.sqrt(3) * noise.attitude_rad)):
            assert np.all(np.abs(error) <= scale * (1 + 1e-9))
            assert np.max(np.abs(error)) > 0.3 * scale
        seen_positions.append(position)
    np.testing.assert_array_equal(seen_positions[0], seen_positions[1])
    assert not np.allclose(seen_positions[0], seen_positions[2])
