"""MPCController: frames of its state, nominal landing in MuJoCo, failure handling."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.frames import euler_zyx_to_quat
from atmo_deploy.mpc import BlendedCost, MPCConfig, MPCController, mpc_state
from atmo_deploy.mpc.cost import HARDWARE_FLIGHT, HARDWARE_NEAR_GROUND
from atmo_deploy.simulate import InitialState, Push, fly_episode
from atmo_deploy.vehicle import load_vehicle


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


class _Statuses:
    """Records the MPC's raw commands and its status after every tick."""

    def __init__(self, inner: MPCController) -> None:
        self.inner, self.name, self.control_period = inner, inner.name, inner.control_period
        self.statuses: list[str] = []
        self.commands: list[Command] = []

    def reset(self) -> None:
        self.inner.reset()
        self.statuses, self.commands = [], []

    def act(self, state: VehicleState) -> Command:
        command = self.inner.act(state)
        self.statuses.append(self.inner.last_status)
        self.commands.append(command)
        return command


@pytest.fixture(scope="module")
def nominal(vehicle):
    controller = _Statuses(MPCController(vehicle))
    return controller, fly_episode(controller, vehicle, duration_s=4.0)


def _state(time_s=0.0, position=(0.0, 0.0, 1.25), quat=(1.0, 0.0, 0.0, 0.0), velocity=(0, 0, 0),
           rates=(0, 0, 0), tilt=0.0, goal=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(time_s=time_s, position_enu=np.array(position, dtype=float),
                        quat_enu_flu=np.array(quat, dtype=float),
                        velocity_enu=np.array(velocity, dtype=float),
                        rates_flu=np.array(rates, dtype=float), tilt_rad=tilt,
                        goal_enu=np.array(goal, dtype=float))


def test_mpc_state_is_ned_frd_relative_to_the_goal():
    # Nose pointing north (ENU yaw +90 deg) is NED yaw 0; 10 deg roll right wing down in FLU is
    # a positive FRD roll; climbing is negative NED vz; a left (FLU +y) rate is -y in FRD.
    quat = euler_zyx_to_quat(np.radians(10.0), 0.0, np.pi / 2)
    state = _state(position=(1.0, 2.0, 1.5), quat=quat, velocity=(0.1, 0.2, 0.3),
                   rates=(0.01, 0.02, 0.03), goal=(0.5, 0.5, 0.0))
    x = mpc_state(state)
    np.testing.assert_allclose(x[:3], [1.5, 0.5, -1.5])
    np.testing.assert_allclose(x[3:6], [0.0, 0.0, np.radians(10.0)], atol=1e-12)
    np.testing.assert_allclose(x[6:9], [0.2, 0.1, -0.3])
    np.testing.assert_allclose(x[9:12], [0.01, -0.02, -0.03])


def test_nominal_landing_from_1_25_m(nominal):
    controller, result = nominal
    outcome = result.outcome
    assert outcome.touched_down[0] and not outcome.belly_landing[0]
    assert outcome.touchdown_distance[0] < 0.4
    assert np.degrees(outcome.touchdown_tilt_rad[0]) >= 55.0
    assert outcome.touchdown_speed[0] <= 1.2
    assert outcome.final_distance[0] < 0.4
    assert controller.inner.last_status == "grounded"
    # Motors cut on the ground, arms on to the drive configuration.
    assert np.all(result.motors[-10:] == 0.0)
    assert result.tilt_rad[-1] > np.radians(80.0)


def test_nominal_landing_with_the_motor_lag_model(vehicle):
    controller = MPCController(vehicle, MPCConfig(motor_lag=True))
    assert controller.model.nx == 16
    outcome = fly_episode(controller, vehicle, duration_s=4.0).outcome
    assert outcome.touched_down[0] and not outcome.belly_landing[0]
    assert outcome.touchdown_distance[0] < 0.4
    assert np.degrees(outcome.touchdown_tilt_rad[0]) >= 55.0
    assert outcome.touchdown_speed[0] <= 1.2


def test_nominal_landing_with_the_hardware_weights(vehicle):
    """The released hardware weight sets (velocity tracking) also land within the acceptance."""
    cost = BlendedCost(flight=HARDWARE_FLIGHT, near_ground=HARDWARE_NEAR_GROUND)
    outcome = fly_episode(MPCController(vehicle, MPCConfig(cost=cost)), vehicle,
                          duration_s=4.0).outcome
    assert outcome.touched_down[0] and not outcome.belly_landing[0]
    assert outcome.touchdown_distance[0] < 0.4
    assert np.degrees(outcome.touchdown_tilt_rad[0]) >= 55.0
    assert outcome.touchdown_speed[0] <= 1.2


def test_nominal_flight_never_leaves_the_solver(nominal):
    """Every tick of the nominal flight is a successful RTI step until the wheels are down, and
    every command is within its bounds (the harness would clip an invalid one)."""
    controller, _ = nominal
    statuses = controller.statuses
    grounded_from = statuses.index("grounded")
    assert set(statuses[:grounded_from]) == {"ok"}
    assert set(statuses[grounded_from:]) == {"grounded"}
    assert all(command.is_valid() for command in controller.commands)


def test_reset_makes_episodes_repeat(vehicle, nominal):
    controller, first = nominal
    second = fly_episode(controller.inner, vehicle, duration_s=1.0)
    np.testing.assert_allclose(second.motors, first.motors[: len(second.motors)], atol=1e-9)


def test_non_finite_state_holds_the_plan_then_failsafe(vehicle):
    controller = MPCController(vehicle)
    period = controller.control_period
    command = controller.act(_state())
    assert controller.last_status == "ok" and command.is_valid()
    assert controller.last_solve_ms > 0.0
    plan = controller.last_inputs.copy()
    bad = _state(time_s=period, velocity=(np.nan, 0.0, 0.0))
    held = controller.act(bad)
    assert controller.last_status == "hold" and held.is_valid()
    fraction = period / controller.config.solver.interval_s  # the plan, shifted by one tick
    np.testing.assert_allclose(held.motors, (1 - fraction) * plan[0] + fraction * plan[1])
    for tick in range(2, controller.config.max_hold_ticks + 1):
        assert controller.act(dataclasses.replace(bad, time_s=tick * period)).is_valid()
        assert controller.last_status == "hold"
    failsafe = controller.act(dataclasses.replace(bad, time_s=20 * period))
    assert controller.last_status == "failsafe"
    assert failsafe.is_valid() and failsafe.tilt_rate == -1.0
    hover = controller.model.hover_command(0.0)
    np.testing.assert_allclose(failsafe.motors, hover)
    recovered = controller.act(_state(time_s=21 * period))
    assert controller.last_status == "ok" and recovered.is_valid()


def test_diverging_state_does_not_crash(vehicle):
    controller = MPCController(vehicle)
    controller.act(_state())
    wild = _state(time_s=0.02, velocity=(1e200, -1e200, 1e200), rates=(1e150, 0, 0))
    command = controller.act(wild)
    assert isinstance(command, Command) and command.is_valid()
    assert controller.last_status in ("hold", "failsafe")


class _Blackout:
    """Wraps a controller and hands it NaN states between two times (a lost estimator)."""

    def __init__(self, inner: MPCController, start_s: float, end_s: float) -> None:
        self.inner, self.start_s, self.end_s = inner, start_s, end_s
        self.name, self.control_period = inner.name, inner.control_period
        self.statuses: list[str] = []

    def reset(self) -> None:
        self.inner.reset()

    def act(self, state: VehicleState) -> Command:
        if self.start_s <= state.time_s < self.end_s:
            state = dataclasses.replace(state, position_enu=np.full(3, np.nan))
        command = self.inner.act(state)
        self.statuses.append(self.inner.last_status)
        return command


def test_short_state_blackout_in_flight_is_flown_through(vehicle):
    wrapped = _Blackout(MPCController(vehicle), 0.99, 1.09)  # states of t = 1.00 .. 1.08 s
    result = fly_episode(wrapped, vehicle, duration_s=4.0)
    assert wrapped.statuses.count("hold") == 5
    assert "failsafe" not in wrapped.statuses
    outcome = result.outcome
    assert outcome.touched_down[0] and not outcome.belly_landing[0]
    assert outcome.touchdown_distance[0] < 0.4


def test_yaw_stays_continuous_across_plus_minus_pi(vehicle):
    """Euler yaw jumps from +179 to -179 deg between two ticks; the MPC state must continue at
    181 deg (a 2 deg turn), not 358 deg away from its plan and its yaw reference."""
    controller = MPCController(vehicle)
    left = euler_zyx_to_quat(0.0, 0.0, np.radians(-89.0))  # ENU yaw -89 deg = NED yaw 179 deg
    right = euler_zyx_to_quat(0.0, 0.0, np.radians(-91.0))  # NED yaw 181 deg, reads -179
    controller.act(_state(quat=left))
    assert np.degrees(controller.last_plan[0, 3]) == pytest.approx(179.0)
    assert np.degrees(mpc_state(_state(quat=right))[3]) == pytest.approx(-179.0)
    controller.act(_state(time_s=0.02, quat=right))
    assert np.degrees(controller.last_plan[0, 3]) == pytest.approx(181.0)
    assert np.all(np.abs(np.degrees(controller.last_plan[:, 3]) - 180.0) < 10.0)


def test_hard_push_is_flown_through_failed_steps(vehicle):
    """8 c_T for 0.1 s (225 N) tumbles the robot: plans from the warm start diverge for some
    ticks (the Euler singularity ahead), the controller holds its last plan and lands."""
    wrapped = _Statuses(MPCController(vehicle, MPCConfig(motor_lag=True)))
    angle = np.radians(51.4)
    push = Push(force_flu=(225.2 * np.cos(angle), 225.2 * np.sin(angle), 0.0), start_s=0.5,
                duration_s=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning escapes
        result = fly_episode(wrapped, vehicle, initial_state=InitialState(position_enu=(0, 0, 2.0)),
                             push=push)
    assert wrapped.statuses.count("hold") >= 3
    assert np.all(np.isfinite(result.motors))
    assert result.outcome.touched_down[0] and not result.outcome.belly_landing[0]
