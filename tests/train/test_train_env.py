"""The training environment on real MuJoCo: shapes, delay line, physics of the randomised
parameters, pushes and terminations, against hand-computed numbers."""

import dataclasses
import math

import numpy as np
import pytest

from atmo_deploy import contract
from atmo_deploy.train.config import EnvConfig, RewardConfig
from atmo_deploy.train.domain import (
    ParameterRange,
    default_ranges,
    ranges_from_randomization,
    sample_domain,
)
from atmo_deploy.train.env import CRITIC_OBS_SIZE, AtmoEnv
from atmo_deploy.vehicle import load_vehicle, static_hover_trim

VEHICLE = load_vehicle(None)
RANGES = default_ranges(VEHICLE)


def make_env(n=4, **overrides):
    config = dataclasses.replace(EnvConfig(num_envs=n, nthread=1), **overrides)
    return AtmoEnv(VEHICLE, config, RewardConfig(), RANGES, seed=3)


def level_start(env, height=1.5, yaw=0.0, **fields):
    spec = env.sample_episodes(env.num_envs)
    n = env.num_envs
    spec.position_enu[:] = [0.0, 0.0, height]
    spec.quat_enu_flu[:] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    spec.velocity_enu[:] = 0.0
    spec.rates_flu[:] = 0.0
    spec.tilt_rad[:] = 0.0
    spec.push_duration_s[:] = 0.0
    for name, value in fields.items():
        getattr(spec, name)[:] = value
    spec.motor_state[:] = env.initial_motor_state(spec.domain.thrust_coefficient,
                                                  spec.tilt_rad)
    env.reset(np.arange(n), spec)
    return spec


def hover_action(env):
    trim = static_hover_trim(env.model, 0.0)
    action = np.zeros((env.num_envs, 5))
    action[:, :4] = 2.0 * trim - 1.0
    return action


def test_shapes_and_finite_values_under_random_actions():
    env = make_env(8)
    rng = np.random.default_rng(0)
    for _ in range(60):
        step = env.step(rng.uniform(-1, 1, (8, 5)))
        assert step.policy_obs.shape == (8, contract.OBS_SIZE)
        assert step.critic_obs.shape == (8, CRITIC_OBS_SIZE)
        assert np.all(np.isfinite(step.policy_obs)) and np.all(np.isfinite(step.critic_obs))
        assert np.all(np.isfinite(step.reward))
    assert set(step.terms) >= {"tilt", "died", "touchdown_bonus", "contact_in_acceptance"}


def test_delay_line_state_is_one_step_old_history_is_current():
    env = make_env(2, observation_noise=False, randomize=False)
    assert np.all(env.spec.domain.delay_steps == 1)  # nominal 0.02 s at 50 Hz
    level_start(env)
    action = hover_action(env)
    critic_before = env.observations()[1].copy()
    action[:, 4] = 0.3
    step = env.step(action)
    # State slots: the policy sees the previous step's true state; history is this step's.
    np.testing.assert_allclose(step.policy_obs[:, :19], critic_before[:, :19], atol=1e-6)
    np.testing.assert_allclose(step.policy_obs[:, 19:24], action, atol=1e-6)
    np.testing.assert_allclose(step.policy_obs[:, 19:], step.critic_obs[:, 19:69], atol=1e-6)
    assert not np.allclose(step.critic_obs[:, :19], critic_before[:, :19])


def test_hover_trim_holds_and_thrust_coefficient_scales_acceleration():
    env = make_env(3, randomize=False, observation_noise=False)
    spec = level_start(env)
    # Scale c_T per env: nominal, +20 %, -20 %, keep the motor state at the nominal trim.
    scale = np.array([1.0, 1.2, 0.8])
    spec.domain.thrust_coefficient *= scale[:, None]
    spec.motor_state[:] = static_hover_trim(env.model, 0.0)
    env.reset(np.arange(3), spec)
    for _ in range(10):  # 0.2 s
        step = env.step(hover_action(env))
    vz = step.vertical_velocity
    # a = g (scale - 1): 0, +1.962, -1.962 m/s^2 -> v_z after 0.2 s = 0, +0.392, -0.392 m/s.
    np.testing.assert_allclose(vz, 9.81 * (scale - 1.0) * 0.2, atol=0.03)


def test_motor_time_constant_is_the_exact_first_order_lag():
    env = make_env(2, randomize=False)
    spec = level_start(env)
    spec.domain.motor_time_constant[:] = [0.10, 0.20]
    spec.motor_state[:] = 0.0
    env.reset(np.arange(2), spec)
    action = np.ones((2, 5))
    action[:, 4] = 0.0
    env.step(action)
    motor = env._act[:, list(env.index.motor_act)]
    np.testing.assert_allclose(motor[:, 0], 1.0 - np.exp(-0.02 / np.array([0.10, 0.20])),
                               rtol=1e-6)


def test_tilt_rate_limit_per_environment():
    env = make_env(2, randomize=False)
    spec = level_start(env, height=2.5)
    spec.domain.tilt_rate_limit[:] = [0.8 * math.pi / 8, 1.2 * math.pi / 8]
    env.reset(np.arange(2), spec)
    action = hover_action(env)
    action[:, 4] = 1.0
    for _ in range(50):  # 1 s at full tilt rate
        step = env.step(action)
    np.testing.assert_allclose(step.tilt_rad, [0.8 * math.pi / 8, 1.2 * math.pi / 8], atol=0.02)


def test_body_frame_push_acts_along_the_rotated_axis():
    env = make_env(1, randomize=False, observation_noise=False)
    level_start(env, yaw=math.pi / 2, push_force_flu=[20.0, 0.0, 0.0], push_start_s=0.0,
                push_duration_s=0.1, push_moment_flu=0.0)
    for _ in range(5):
        step = env.step(hover_action(env))
    velocity = step.critic_obs[0, 12:15]  # critic slots 12:15: true velocity (world)
    # Body x points to world +y: v_y = F t / m = 20 * 0.1 / 5.488 = 0.364 m/s.
    assert velocity[1] == pytest.approx(20.0 * 0.1 / VEHICLE.total_mass, abs=0.03)
    assert abs(velocity[0]) < 0.03


@pytest.mark.parametrize("field,value", [
    ("velocity_enu", [2.5, 0.0, 0.0]),
    ("position_enu", [1.6, 0.0, 1.5]),
    ("position_enu", [0.0, 0.0, 3.2]),
])
def test_envelope_terminations(field, value):
    env = make_env(1, randomize=False)
    level_start(env, **{field: value})
    step = env.step(hover_action(env))
    assert step.terminated[0] and not step.truncated[0]
    assert step.terms["died"][0] == pytest.approx(RewardConfig().died)


def test_belly_landing_terminates_and_time_limit_truncates():
    env = make_env(1, randomize=False)
    level_start(env, height=0.25)
    action = -np.ones((1, 5))  # motors off, no tilt: falls flat onto the base
    ended = False
    for _ in range(40):
        step = env.step(action, auto_reset=False)
        if step.terminated[0]:
            ended = True
            assert step.base_contact[0] and not step.wheel_contact[0]
            break
    assert ended
    env = make_env(1, randomize=False, episode_length_s=0.1)
    level_start(env)
    results = [env.step(hover_action(env)) for _ in range(5)]
    assert [bool(r.truncated[0]) for r in results] == [False] * 4 + [True]


def test_domain_sampling_respects_the_paper_ranges():
    rng = np.random.default_rng(0)
    d = sample_domain(rng, RANGES, VEHICLE, 4000, per_rotor=False, control_period=0.02,
                      max_delay_steps=3)
    ct = d.thrust_coefficient
    assert np.all(ct[:, 0] == ct[:, 3])
    assert ct.min() >= 0.8 * 28.15 - 1e-9 and ct.max() <= 1.2 * 28.15 + 1e-9
    assert ct.min() < 0.82 * 28.15 and ct.max() > 1.18 * 28.15
    assert d.moment_coefficient.min() >= 0.8 * 0.018 - 1e-12
    assert d.moment_coefficient.max() <= 1.2 * 0.018 + 1e-12
    assert d.motor_time_constant.min() >= 0.10 and d.motor_time_constant.max() <= 0.20
    assert np.mean(d.motor_time_constant) == pytest.approx(0.15, abs=0.005)
    rate = math.pi / 8
    assert 0.8 * rate <= d.tilt_rate_limit.min() and d.tilt_rate_limit.max() <= 1.2 * rate
    # Latency U(0, 0.04) s rounded to 20 ms steps: 0, 1, 2 with probabilities 1/4, 1/2, 1/4.
    counts = np.bincount(d.delay_steps, minlength=3) / d.delay_steps.size
    np.testing.assert_allclose(counts, [0.25, 0.5, 0.25], atol=0.03)
    per_rotor = sample_domain(rng, RANGES, VEHICLE, 100, per_rotor=True, control_period=0.02,
                              max_delay_steps=3)
    assert not np.allclose(per_rotor.thrust_coefficient[:, 0], per_rotor.thrust_coefficient[:, 1])


def test_ranges_from_a_randomization_file_object():
    data = {"parameters": {
        "thrust_coefficient": {"nominal": 30.0, "low": 27.0, "high": 33.0},
        "moment_coefficient": {"nominal": 0.018, "low": 0.017, "high": 0.019},
        "motor_time_constant": {"nominal": 0.12, "low": 0.10, "high": 0.14},
        "observation_delay": {"nominal": 0.03, "low": 0.02, "high": 0.04},
        "tilt_rate_limit": {"nominal": 0.4, "low": 0.35, "high": 0.45},
    }}
    ranges = ranges_from_randomization(data)
    assert ranges.thrust_coefficient == ParameterRange(30.0, 27.0, 33.0)
    d = sample_domain(np.random.default_rng(1), ranges, VEHICLE, 500, False, 0.02, 3)
    assert d.thrust_coefficient.min() >= 27.0 and d.thrust_coefficient.max() <= 33.0
    assert set(np.unique(d.delay_steps)) == {1, 2}
    from atmo_deploy.errors import AtmoError
    del data["parameters"]["tilt_rate_limit"]
    with pytest.raises(AtmoError, match="tilt_rate_limit"):
        ranges_from_randomization(data)
