"""The benchmark's grid, and the pushes as the simulators apply them (impulse = F x 0.1 s)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from atmo_deploy.bench.grid import (
    FAILURE_EFFICIENCY,
    PUSH_DURATION_S,
    PUSH_START_S,
    condition_efficiency,
    impulse_ns,
    parse_grid,
)
from atmo_deploy.control import Command
from atmo_deploy.errors import AtmoError
from atmo_deploy.frames import quat_to_matrix
from atmo_deploy.vehicle import ModelIndex, composite_com, default_vehicle, load_model

C_T = 28.15  # N, ATMO's thrust coefficient (atmo-robot.md section 4)


def test_default_grid_is_the_released_benchmark():
    grid = parse_grid("8x8")
    assert grid.size == 64
    np.testing.assert_allclose(grid.angles_deg, np.linspace(0.0, 90.0, 8))
    np.testing.assert_allclose(grid.magnitudes_ct, np.linspace(0.6, 8.0, 8))
    # atmo-robot.md section 8: 0.6 c_T = 16.9 N to 8 c_T = 225.2 N.
    forces = grid.forces_body(C_T)
    norms = np.linalg.norm(forces, axis=1)
    assert norms.min() == pytest.approx(16.89, abs=0.01)
    assert norms.max() == pytest.approx(225.2, abs=0.01)
    # First quadrant of the body xy plane, nothing vertical.
    assert np.all(forces[:, 0] >= -1e-9) and np.all(forces[:, 1] >= -1e-9)
    assert np.all(forces[:, 2] == 0.0)
    angles, magnitudes = grid.pushes()
    i = int(np.argmax((angles == 90.0) & (magnitudes == 8.0)))
    np.testing.assert_allclose(forces[i], [0.0, 225.2, 0.0], atol=1e-6)


def test_grid_parsing_and_conditions():
    assert parse_grid(" 3X5 ").size == 15
    for text in ("8", "8x", "axb", "0x4"):
        with pytest.raises(AtmoError):
            parse_grid(text)
    assert condition_efficiency("nominal") is None
    assert condition_efficiency("failure") == (0.8, 0.9, 0.85, 1.1)
    with pytest.raises(AtmoError, match="unknown condition"):
        condition_efficiency("broken")
    assert impulse_ns(1.0, C_T) == pytest.approx(2.815)


class ZeroThrust:
    """Motors off, tilt held: the robot falls freely and only the push acts horizontally."""

    name = "zero"
    control_period = 0.02

    def reset(self) -> None:
        """Nothing to reset."""

    def act(self, state) -> Command:
        """Motors off."""
        return Command(motors=np.zeros(4), tilt_rate=0.0)


def _expected_momentum(force_flu: np.ndarray) -> np.ndarray:
    return force_flu[:2] * PUSH_DURATION_S  # body = world axes at yaw 0 (N s)


def test_episode_harness_push_impulse_and_timing():
    from atmo_deploy.simulate import InitialState, Push, fly_episode

    vehicle = default_vehicle()
    force = np.array([150.0, 80.0, 0.0])
    result = fly_episode(
        ZeroThrust(), vehicle, initial_state=InitialState(position_enu=(0.0, 0.0, 20.0),
                                                          motor_command=(0.0, 0.0, 0.0, 0.0)),
        duration_s=1.0, observation_delay_s=0.0,
        push=Push(force_flu=tuple(force), start_s=PUSH_START_S, duration_s=PUSH_DURATION_S))
    # The push acts at the base COM, 27 mm below the robot's COM, so the body also rotates:
    # the robot's COM velocity is the base velocity plus omega x (base -> COM), rigid at tilt 0.
    model = load_model(vehicle)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    index = ModelIndex.of(model)
    offset_flu = composite_com(model, data, index) - data.xpos[index.base_body]
    rotation = quat_to_matrix(result.quat_enu_flu)
    com_velocity = result.velocity_enu + np.einsum(
        "tij,tj->ti", rotation, np.cross(result.rates_flu, offset_flu))
    before = result.time_s <= PUSH_START_S - 1e-9
    after = result.time_s >= PUSH_START_S + PUSH_DURATION_S - 1e-9
    # Nothing horizontal before the push; F x 0.1 s of horizontal momentum after it (1 %).
    np.testing.assert_allclose(com_velocity[before, :2], 0.0, atol=1e-9)
    momentum = com_velocity[after, :2] * vehicle.total_mass
    np.testing.assert_allclose(momentum, np.tile(_expected_momentum(force), (len(momentum), 1)),
                               rtol=0.01)


def test_batched_env_push_impulse_and_timing():
    from atmo_deploy.train.config import EnvConfig, RewardConfig
    from atmo_deploy.train.domain import default_ranges
    from atmo_deploy.train.env import AtmoEnv

    vehicle = default_vehicle()
    grid = parse_grid("2x2")
    forces = grid.forces_body(C_T)
    n = grid.size
    env = AtmoEnv(vehicle, EnvConfig(num_envs=n, randomize=False, push=False,
                                     observation_noise=False, max_speed=1e3,
                                     max_distance_xy=1e3, max_height=1e3),
                  RewardConfig(), default_ranges(vehicle), seed=0)
    spec = env.sample_episodes(n)
    spec.position_enu[:] = [0.0, 0.0, 30.0]
    spec.quat_enu_flu[:] = [1.0, 0.0, 0.0, 0.0]
    spec.velocity_enu[:] = 0.0
    spec.rates_flu[:] = 0.0
    spec.tilt_rad[:] = 0.0
    spec.motor_state[:] = 0.0
    spec.push_force_flu[:] = forces
    spec.push_moment_flu[:] = 0.0
    spec.push_start_s[:] = PUSH_START_S
    spec.push_duration_s[:] = PUSH_DURATION_S
    env.reset(np.arange(n), spec)
    sensordata = env.batch.bind("sensordata")
    com = env.index.com_velocity
    motors_off = np.tile([-1.0, -1.0, -1.0, -1.0, 0.0], (n, 1)).astype(np.float32)
    momentum = []
    for _ in range(round(1.0 / vehicle.simulation.control_period)):
        env.step(motors_off, auto_reset=False)
        momentum.append(sensordata[:, com][:, :2].copy() * vehicle.total_mass)
    momentum = np.array(momentum)  # (steps, n, 2)
    # The horizontal momentum of the whole robot after the push equals F x 0.1 s: magnitude
    # within 1 %, direction within 1 deg (the push is body-fixed and the body turns a little
    # while it acts).
    expected = forces[:, :2] * PUSH_DURATION_S
    final = momentum[-1]
    np.testing.assert_allclose(np.linalg.norm(final, axis=1), np.linalg.norm(expected, axis=1),
                               rtol=0.01)
    heading_error = np.degrees(np.arctan2(final[:, 1], final[:, 0])
                               - np.arctan2(expected[:, 1], expected[:, 0]))
    assert np.max(np.abs(heading_error)) < 1.0
    # And it was zero before the push began (step k ends at (k + 1) x 20 ms).
    np.testing.assert_allclose(momentum[: round(PUSH_START_S / 0.02) - 1], 0.0, atol=1e-6)


def test_failure_efficiency_is_the_papers():
    assert FAILURE_EFFICIENCY == (0.8, 0.9, 0.85, 1.1)
    assert math.isclose(sum(FAILURE_EFFICIENCY) / 4, 0.9125)
