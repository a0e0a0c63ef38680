"""Disturbance models (atmo_deploy.disturbance): each model's force statistics (mean, σ, duty)
measured on a batch of environments against its documented values, redraw and sharing as the
released code does them, the benchmark grid as every model's special case, and the forces
the batched MuJoCo environment really applies."""

import dataclasses
import math

import numpy as np
import pytest

from atmo_deploy.disturbance import (
    MODELS,
    Disturbance,
    Pulses,
    documented_statistics,
    parse_model,
)
from atmo_deploy.errors import AtmoError
from atmo_deploy.train.config import EnvConfig, RewardConfig
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import AtmoEnv
from atmo_deploy.vehicle import load_vehicle

C_T, C_M = 28.15, 0.018  # N, m (atmo-robot.md section 4)
DT, LENGTH = 0.02, 5.0
STEPS = round(LENGTH / DT)
CANDIDATES = ("paper", "released-2db3e793", "released-head", "white", "released-head+white",
              "paper+white", "bias", "paper+bias")


def run_episodes(model, envs, episodes, seed=0):
    """Body-frame force (steps, envs, 3) and moment of ``episodes`` episodes of ``envs``."""
    rng = np.random.default_rng(seed)
    disturbance = Disturbance(model, envs, C_T, C_M, LENGTH)
    forces, moments = [], []
    for _ in range(episodes):
        disturbance.reset(np.arange(envs), disturbance.sample(rng, envs))
        for k in range(STEPS):
            force, moment = disturbance.wrench_flu(rng, np.full(envs, k * DT))
            forces.append(force.copy())
            moments.append(moment.copy())
    return np.array(forces), np.array(moments)


@pytest.mark.parametrize("name", CANDIDATES)
def test_each_model_applies_its_documented_mean_sigma_and_duty(name):
    model = parse_model(name)
    expected = documented_statistics(model, C_T, C_M, LENGTH)
    envs, episodes = 2048, 3
    force, moment = run_episodes(model, envs=envs, episodes=episodes)
    on = np.linalg.norm(force, axis=2) > 0
    assert on.mean() == pytest.approx(expected["duty"], rel=0.05)
    sigma = force[on].std(axis=0)  # per body component, over the steps where it acts
    np.testing.assert_allclose(sigma, expected["force_sigma_n"], rtol=0.08)
    moment_sigma = moment[on].std(axis=0)
    np.testing.assert_allclose(moment_sigma[:2], expected["moment_sigma_nm"], rtol=0.08)
    np.testing.assert_allclose(moment_sigma[2], expected["yaw_moment_sigma_nm"], rtol=0.08)
    # Zero mean: within 4 standard errors of the mean of the active samples (shared scalars
    # of the released models make their samples correlated within a step: one per step).
    # A bias is one draw per episode and environment.
    independent = (on.sum() if model.pulse is None or not model.pulse.shared else on.shape[0])
    if model.bias is not None:
        independent = envs * episodes
    bound = 4 * expected["force_sigma_n"] / math.sqrt(independent)
    assert np.all(np.abs(force[on].mean(axis=0) - expected["force_mean_n"]) < bound)


def test_documented_figures_are_the_sources_numbers():
    paper = documented_statistics(parse_model("paper"), C_T, C_M, LENGTH)
    assert paper["duty"] == pytest.approx(0.02)  # E[T*] 0.1 s of 5 s
    assert paper["force_sigma_n"] == pytest.approx(0.2 * C_T / 3)  # |F| ~ U(0, 5.63 N)
    head = documented_statistics(parse_model("released-head"), C_T, C_M, LENGTH)
    assert head["force_sigma_n"] == pytest.approx(56.3, abs=0.05)  # 4 kT x 0.5
    assert head["moment_sigma_nm"] == pytest.approx(0.101, abs=0.001)  # 4 kT kM x 0.05
    old = documented_statistics(parse_model("released-2db3e793"), C_T, C_M, LENGTH)
    assert old["force_sigma_n"] == pytest.approx(5.63, abs=0.005) and old["duty"] == 0.1
    white = documented_statistics(parse_model("white"), C_T, C_M, LENGTH)
    assert white["duty"] == 1.0
    assert white["force_sigma_n"] == pytest.approx(4 * C_T * 0.2 / math.sqrt(3))


def test_released_pushes_are_redrawn_every_step_with_one_scalar_for_all_envs():
    force, _ = run_episodes(parse_model("released-head"), envs=256, episodes=1)
    on = np.linalg.norm(force, axis=2) > 0
    step = int(np.argmax(on.sum(axis=1)))  # the step with the most environments pushed
    magnitudes = np.abs(force[step][on[step]])
    np.testing.assert_allclose(magnitudes, magnitudes[0, 0])  # sign vector x one scalar
    env = int(np.argmax(on.sum(axis=0)))
    assert len({float(np.abs(f[0])) for f in force[on[:, env], env]}) == on[:, env].sum()
    # The paper's push is one constant force per episode.
    paper, _ = run_episodes(parse_model("paper"), envs=256, episodes=1)
    on = np.linalg.norm(paper, axis=2) > 0
    env = int(np.argmax(on.sum(axis=0)))
    assert on[:, env].sum() > 1
    assert np.ptp(paper[on[:, env], env], axis=0).max() == 0.0


def test_a_bias_is_held_for_the_whole_episode_and_redrawn_at_the_next():
    force, moment = run_episodes(parse_model("bias"), envs=64, episodes=2)
    first, second = force[:STEPS], force[STEPS:]
    assert np.ptp(first, axis=0).max() == 0.0 and np.ptp(second, axis=0).max() == 0.0
    assert np.all(first[0] != second[0])
    assert np.ptp(moment[:STEPS], axis=0).max() == 0.0
    roll_pitch = 1.6 * C_T * C_M  # 0.81 N m: the documented bound
    assert np.abs(moment[:, :, :2]).max() <= roll_pitch
    assert np.abs(moment[:, :, :2]).max() > 0.9 * roll_pitch
    assert np.abs(moment[:, :, 2]).max() <= 0.1 * C_T * C_M
    half = parse_model("paper+bias", bias_scale=0.5).bias
    assert (half.force_ct, half.moment_ct_cm, half.yaw_moment_ct_cm) == (0.025, 0.8, 0.05)


@pytest.mark.parametrize("name", MODELS)
def test_every_model_gives_the_benchmark_grid_as_its_given_pulses_case(name):
    grid = np.array([[16.89, 0.0, 0.0], [0.0, 225.2, 0.0], [100.0, 100.0, 0.0]])
    n = len(grid)
    rng = np.random.default_rng(1)
    disturbance = Disturbance(parse_model(name).given(), n, C_T, C_M, LENGTH)
    disturbance.reset(np.arange(n), Pulses(grid, np.zeros((n, 3)), np.full(n, 0.5),
                                           np.full(n, 0.1)))
    for k in range(STEPS):
        force, moment = disturbance.wrench_flu(rng, np.full(n, k * DT))
        pushed = 25 <= k < 30  # steps starting at 0.50 ... 0.58 s
        np.testing.assert_array_equal(force, grid if pushed else 0.0)
        np.testing.assert_array_equal(moment, 0.0)


def test_model_names_are_checked():
    assert parse_model("released-head+white").white is not None
    with pytest.raises(AtmoError, match="unknown disturbance model 'gust'"):
        parse_model("paper+gust")
    with pytest.raises(AtmoError, match="at most one pulse"):
        parse_model("paper+released-head")
    vehicle = load_vehicle(None)
    with pytest.raises(AtmoError, match="unknown disturbance"):
        AtmoEnv(vehicle, EnvConfig(num_envs=2, disturbance="storm"), RewardConfig(),
                default_ranges(vehicle))


def test_the_batched_env_applies_the_models_wrench_on_the_base():
    vehicle = load_vehicle(None)
    config = dataclasses.replace(EnvConfig(num_envs=16, nthread=1),
                                 disturbance="released-head+white", max_speed=math.inf,
                                 max_distance_xy=math.inf,
                                 max_height=math.inf, max_body_rate=math.inf,
                                 terminate_on_belly_landing=False)
    env = AtmoEnv(vehicle, config, RewardConfig(), default_ranges(vehicle), seed=4)
    xfrc = env.batch.bind("xfrc_applied")
    hover = np.zeros((16, 5))
    for _ in range(40):
        env.step(hover, auto_reset=False)
        d = env.disturbance
        active = d.active((env.steps - 1) * env.dt)
        body_force = d.pulses.force_flu * active[:, None] + d.white_force_flu
        body_moment = d.pulses.moment_flu * active[:, None] + d.white_moment_flu
        base = xfrc[:, env.index.base_body]
        # Rotated body -> world: same magnitude.
        np.testing.assert_allclose(np.linalg.norm(base[:, :3], axis=1),
                                   np.linalg.norm(body_force, axis=1), rtol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(base[:, 3:], axis=1),
                                   np.linalg.norm(body_moment, axis=1), rtol=1e-9)
    assert np.all(np.linalg.norm(xfrc[:, env.index.base_body, :3], axis=1) > 0)
