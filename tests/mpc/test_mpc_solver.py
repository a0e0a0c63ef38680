"""The RTI solver: repeated iterations converge to the exact NLP optimum; failures are reported."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from atmo_deploy.mpc import PredictionModel, SolverOptions
from atmo_deploy.mpc.cost import SIM_FLIGHT, SIM_NEAR_GROUND, BlendedCost, stage_weights
from atmo_deploy.mpc.solver import RTISolver
from atmo_deploy.vehicle import load_vehicle

OPTIONS = SolverOptions()
N = OPTIONS.nodes


@pytest.fixture(scope="module")
def model():
    return PredictionModel(load_vehicle(None), OPTIONS.interval_s)


def _problem(alpha: float, target_height: float):
    x0 = np.array([0.3, -0.2, -1.0, 0.2, 0.05, -0.05, 0.1, 0.0, 0.2, 0.1, -0.1, 0.05])
    reference = np.zeros((N + 1, 12))
    reference[:, 2] = -target_height
    q, r = stage_weights(BlendedCost(), np.full(N + 1, alpha))
    tilts = np.linspace(0.3, 0.6, N + 1)
    return x0, reference, q, r[:-1], tilts


def _ipopt(model, x0, reference, q, r, tilts) -> np.ndarray:
    opti = ca.Opti()
    x = opti.variable(model.nx, N + 1)
    u = opti.variable(4, N)
    cost = 0
    for k in range(N + 1):
        e = x[:, k] - reference[k]
        cost += ca.dot(e, ca.DM(q[k]) * e)
        if k < N:
            cost += ca.dot(u[:, k], ca.DM(r[k]) * u[:, k])
            opti.subject_to(x[:, k + 1] == model.step(x[:, k], u[:, k], tilts[k]))
    opti.subject_to(x[:, 0] == x0)
    opti.subject_to(opti.bounded(0, u, 1))
    opti.minimize(cost)
    opti.set_initial(u, 0.5)
    opti.set_initial(x, np.tile(x0, (N + 1, 1)).T)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-10})
    return np.asarray(opti.solve().value(u)).T


@pytest.mark.parametrize(("alpha", "target_height", "active"),
                         [(0.4, 0.3, 0), (1.0, 2.5, 1), (1.0, 0.0, -1)])
def test_rti_iterations_converge_to_the_nlp_optimum(model, alpha, target_height, active):
    """Hold, climb (upper bounds active) and drop (lower bounds active) problems."""
    problem = _problem(alpha, target_height)
    expected = _ipopt(model, *problem)
    solver = RTISolver(model, OPTIONS)
    solver.initialise(problem[0], np.full(4, 0.5))
    for _ in range(20):
        result = solver.step(*problem)
        assert result.success, result.status
    np.testing.assert_allclose(result.inputs, expected, atol=1e-4)
    saturated = {1: expected > 1 - 1e-6, -1: expected < 1e-6, 0: np.zeros(1, dtype=bool)}
    assert np.any(saturated[active]) == (active != 0)


def test_rti_with_motor_lag_states_converges_to_the_nlp_optimum():
    lagged = PredictionModel(load_vehicle(None), OPTIONS.interval_s, motor_lag=True)
    x0, reference, q, r, tilts = _problem(1.0, 2.5)
    x0 = np.concatenate([x0, np.full(4, 0.4)])  # motors still spinning up
    reference, q = (np.pad(a, ((0, 0), (0, 4))) for a in (reference, q))
    expected = _ipopt(lagged, x0, reference, q, r, tilts)
    solver = RTISolver(lagged, OPTIONS)
    solver.initialise(x0, np.full(4, 0.5))
    for _ in range(20):
        result = solver.step(x0, reference, q, r, tilts)
    assert result.success and result.states.shape == (N + 1, 16)
    np.testing.assert_allclose(result.inputs, expected, atol=1e-4)


def test_one_rti_step_from_hover_holds_hover(model):
    """From rest at the reference with flight weights the first input stays near hover."""
    solver = RTISolver(model, OPTIONS)
    x0 = np.zeros(12)
    x0[2] = -1.0
    solver.initialise(x0, np.full(4, model.hover_command(0.0)))
    q, r = stage_weights(BlendedCost(), np.ones(N + 1))
    result = solver.step(x0, np.tile(x0, (N + 1, 1)), q, r[:-1], np.zeros(N + 1))
    assert result.success
    vertical = np.sum(np.asarray(model.wrench(0.0))[2] * result.inputs[0])
    assert -vertical == pytest.approx(model.mass * 9.81, rel=0.05)


def test_non_finite_state_fails_and_keeps_the_warm_start(model):
    solver = RTISolver(model, OPTIONS)
    x0 = np.zeros(12)
    x0[2] = -1.0
    solver.initialise(x0, np.full(4, 0.5))
    before = solver.inputs.copy()
    problem = _problem(1.0, 1.0)
    bad = x0.copy()
    bad[6] = np.nan
    result = solver.step(bad, *problem[1:])
    assert not result.success
    np.testing.assert_array_equal(solver.inputs, before)


def test_shift_moves_the_plan_forward(model):
    solver = RTISolver(model, OPTIONS)
    solver.initialise(np.zeros(12), np.zeros(4))
    solver.states[:, 2] = np.arange(N + 1, dtype=float)
    solver.inputs[:, 0] = np.arange(N, dtype=float)
    solver.shift(0.25 * OPTIONS.interval_s)
    np.testing.assert_allclose(solver.states[:-1, 2], np.arange(N) + 0.25)
    assert solver.states[-1, 2] == N
    solver.shift(2 * OPTIONS.interval_s)
    np.testing.assert_allclose(solver.inputs[:3, 0], [2.25, 3.25, 4.25])
    before = solver.inputs.copy()
    solver.shift(-0.5)  # a clock step backwards leaves the plan in place
    np.testing.assert_array_equal(solver.inputs, before)


def test_weight_sets_are_the_released_ones():
    assert SIM_FLIGHT.q.tolist() == [10, 10, 20, 0.1, 0.1, 10, 1, 1, 2, 3, 5, 1.5]
    assert SIM_FLIGHT.r == pytest.approx(0.1)
    assert SIM_NEAR_GROUND.q.tolist() == [0] * 9 + [3, 5, 1.5]
    assert SIM_NEAR_GROUND.r == pytest.approx(3.0)
