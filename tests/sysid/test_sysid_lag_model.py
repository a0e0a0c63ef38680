"""The delayed first-order lag against hand calculations and an independent loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atmo_deploy.sysid.lag_model import event_grid, lagged_response, lagged_responses
from atmo_deploy.sysid.synthetic import MotorTruth, lag_at_times


def test_zoh_step_matches_atmo_training_alpha() -> None:
    """sysid.md §2.2: ATMO training uses alpha = 1 - exp(-0.02 / 0.15) = 0.1248 at dt 0.02."""
    times = np.arange(0.0, 0.2001, 0.02)
    grid = event_grid(np.array([-1.0, 0.0]), 0.0, times)
    state = lagged_response(grid, np.array([0.0, 1.0]), 0.15, 0.15)
    assert state[1] == pytest.approx(0.1248, abs=5e-5)
    assert state[5] == pytest.approx(1 - (1 - 0.1248) ** 5, abs=5e-4)


def test_delayed_step_by_hand() -> None:
    """Step 0.2 -> 0.8 at t = 1 s, delay 12 ms, T = 50 ms: x = 0.8 - 0.6 exp(-(t - 1.012)/0.05)."""
    times = np.array([0.5, 1.0, 1.011, 1.012, 1.062, 1.2])
    grid = event_grid(np.array([0.0, 1.0]), 0.012, times)
    state = lagged_response(grid, np.array([0.2, 0.8]), 0.05, 0.05)
    expected = [0.2, 0.2, 0.2, 0.2, 0.8 - 0.6 * math.exp(-1.0), 0.8 - 0.6 * math.exp(-0.188 / 0.05)]
    np.testing.assert_allclose(state, expected, atol=1e-12)


def test_rise_and_fall_constants_by_hand() -> None:
    """Up with T_rise 0.1 s, down with T_fall 0.3 s."""
    times = np.array([0.1, 1.0, 1.3])
    grid = event_grid(np.array([0.0, 1.0]), 0.0, times)
    state = lagged_response(grid, np.array([1.0, 0.0]), 0.1, 0.3, initial=0.0)
    up = 1 - math.exp(-1.0)
    at_one = 1 - math.exp(-10.0)
    np.testing.assert_allclose(state, [up, at_one, at_one * math.exp(-1.0)], rtol=1e-12)


def test_vectorised_solver_matches_reference_loop_with_jitter() -> None:
    rng = np.random.default_rng(3)
    commands = np.sort(rng.uniform(0, 20, 80))
    values = rng.uniform(0.1, 0.9, 80)
    samples = np.sort(rng.uniform(0, 20, 4000))
    truth = MotorTruth(time_constant_rise_s=0.07, time_constant_fall_s=0.21, delay_s=0.013)
    reference = lag_at_times(commands + truth.delay_s, values, samples, truth, float(values[0]))
    grid = event_grid(commands, truth.delay_s, samples)
    fast = lagged_response(grid, values, 0.07, 0.21)
    np.testing.assert_allclose(fast, reference, atol=1e-12)
    symmetric = lagged_responses(grid, np.vstack([values, values**2]), 0.1)
    loop = MotorTruth(time_constant_rise_s=0.1, time_constant_fall_s=0.1)
    np.testing.assert_allclose(
        symmetric[1], lag_at_times(commands + 0.013, values**2, samples, loop,
                                   float(values[0] ** 2)), atol=1e-12)


def test_long_gaps_stay_finite() -> None:
    """An hour-long gap decays fully instead of overflowing exp()."""
    grid = event_grid(np.array([0.0, 1.0]), 0.0, np.array([0.5, 3600.0, 3600.01]))
    state = lagged_response(grid, np.array([0.0, 1.0]), 0.01, 0.01)
    np.testing.assert_allclose(state, [0.0, 1.0, 1.0], atol=1e-12)
