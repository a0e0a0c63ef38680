"""Joint fit of dead time and motor time constant(s), with block-bootstrap 95 % intervals.

Variable projection (sysid.md §2.3): for each candidate delay and time constant the measured
signal is regressed linearly on the lagged command basis (plus an offset), so only the delay
and the time constant(s) are searched: a coarse delay scan at the nominal T, a bounded search
over log T, then Nelder-Mead on (delay, log T) or (delay, log T_rise, log T_fall).

Intervals: circular block bootstrap over whole blocks (steps or time windows), each replicate
solved by one Gauss-Newton step from the full-data optimum with the Jacobian of all
parameters (the linearised bootstrap; exact for a locally linear model, fast because only
per-block sums of J^T J and J^T r are resampled). Fixed seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from atmo_deploy.sysid.estimate import (
    BOOTSTRAP_REPLICATES,
    BOOTSTRAP_SEED,
    dot,
    percentile_interval,
)
from atmo_deploy.sysid.lag_model import EventGrid, event_grid, lagged_response, lagged_responses

MAX_LOG_STEP = 1.0  # bootstrap replicates moving log T by more than this are degenerate
DELAY_STEP_FRACTION = 0.5  # delay finite-difference step, fraction of the sample period


@dataclass
class LagData:
    """Inputs of a lag fit.

    Attributes:
        command_time_s: times at which the command takes a new value (s, ascending).
        basis: command basis per command time, one row per basis function (for a thrust
            model ``[v, v^2]``); the measured signal is a linear combination of their lags.
            The rise/fall model needs a single row (its lag is not linear in the input).
        measurement_time_s: measurement times (s, ascending).
        measurement: measured signal (thrust or RPM^2, any unit).
        block: bootstrap block id per measurement (non-decreasing).
        delay_min_s: smallest delay searched (s); a negative bound lets a fit reveal an offset
            between the command and measurement clocks instead of hiding it at 0.
    """

    command_time_s: np.ndarray
    basis: np.ndarray
    measurement_time_s: np.ndarray
    measurement: np.ndarray
    block: np.ndarray
    delay_min_s: float = 0.0


@dataclass
class LagFit:
    """Result of a lag fit (times in s); ``fall_s`` equals ``rise_s`` for the symmetric model.

    Replicate arrays hold the bootstrap estimates (used to combine several motors).
    """

    delay_s: float
    rise_s: float
    fall_s: float
    delay_ci95: tuple[float, float]
    rise_ci95: tuple[float, float]
    fall_ci95: tuple[float, float]
    coefficients: np.ndarray
    fitted: np.ndarray
    rmse: float
    r2: float
    n: int
    blocks: int
    delay_replicates: np.ndarray
    rise_replicates: np.ndarray
    fall_replicates: np.ndarray
    delay_profile_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    delay_profile_sse: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def time_constant_s(self) -> float:
        """Time constant of the symmetric model (s)."""
        return self.rise_s


class _Objective:
    """SSE of the variable-projection fit as a function of (delay, log T_rise, log T_fall)."""

    def __init__(self, data: LagData):
        self.data = data
        self._grid_key: float | None = None
        self._grid: EventGrid | None = None

    def design(self, delay: float, rise: float, fall: float) -> np.ndarray:
        """Design matrix (measurements x columns): lagged basis rows and an offset."""
        return self.rows(delay, rise, fall).T

    def rows(self, delay: float, rise: float, fall: float) -> np.ndarray:
        """Transposed design (columns x measurements), C-contiguous."""
        key = round(delay, 12)
        if key != self._grid_key:
            self._grid = event_grid(self.data.command_time_s, delay,
                                    self.data.measurement_time_s)
            self._grid_key = key
        assert self._grid is not None
        if rise == fall:
            lagged = lagged_responses(self._grid, self.data.basis, rise)
        else:
            lagged = np.vstack([lagged_response(self._grid, row, rise, fall)
                                for row in self.data.basis])
        return np.vstack([lagged, np.ones(len(self._grid.query))])

    def solve(self, delay: float, rise: float, fall: float) -> tuple[float, np.ndarray,
                                                                     np.ndarray]:
        rows = self.rows(max(delay, self.data.delay_min_s), rise, fall)
        measurement = self.data.measurement
        normal = rows @ rows.T
        rhs = rows @ measurement
        coefficients = np.linalg.solve(normal + 1e-12 * np.trace(normal) * np.eye(len(normal)),
                                       rhs)
        fitted = coefficients @ rows
        residual = measurement - fitted
        return dot(residual, residual), coefficients, fitted

    def sse(self, delay: float, rise: float, fall: float) -> float:
        return self.solve(delay, rise, fall)[0]


def fit_delay_and_lag(data: LagData, delay_max_s: float, resolution_s: float,
                      initial_time_constant_s: float,
                      time_constant_bounds_s: tuple[float, float] = (0.005, 2.0),
                      seed: int = BOOTSTRAP_SEED) -> LagFit:
    """Joint least-squares fit of dead time and one time constant (symmetric lag).

    Args:
        data: commands, measurements and bootstrap blocks.
        delay_max_s: largest dead time searched (s).
        resolution_s: delay scan step (s), normally the median measurement period.
        initial_time_constant_s: T used for the coarse delay scan (s), e.g. the nominal T_m.
        time_constant_bounds_s: search range of T (s).
        seed: bootstrap seed.
    """
    objective = _Objective(data)
    step = max(resolution_s, delay_max_s / 25)
    delays = np.arange(data.delay_min_s, delay_max_s + 1e-12, step)
    profile = np.array([objective.sse(d, initial_time_constant_s, initial_time_constant_s)
                        for d in delays])
    delay = float(delays[np.argmin(profile)])
    bounds = np.log(time_constant_bounds_s)
    log_t = minimize_scalar(lambda x: objective.sse(delay, np.exp(x), np.exp(x)),
                            bounds=bounds, method="bounded", options={"xatol": 1e-3}).x
    start = np.array([delay, log_t])
    simplex = start + np.array([[0.0, 0.0], [step, 0.0], [0.0, 0.05]])
    result = minimize(lambda p: objective.sse(p[0], np.exp(p[1]), np.exp(p[1])), start,
                      method="Nelder-Mead", options=_simplex_options(simplex, objective, start))
    delay, log_t = float(max(result.x[0], data.delay_min_s)), float(result.x[1])
    time_constant = float(np.exp(log_t))
    total, coefficients, fitted = objective.solve(delay, time_constant, time_constant)

    def design_at(p: np.ndarray) -> np.ndarray:
        return objective.design(max(p[0], data.delay_min_s), np.exp(p[1]), np.exp(p[1]))

    replicates = _linearised_bootstrap(design_at, np.array([delay, log_t]), coefficients, data,
                                       resolution_s, seed)
    delay_reps, t_reps = replicates[:, 0], np.exp(replicates[:, 1])
    blocks = len(np.unique(data.block))
    t_ci = percentile_interval(t_reps, time_constant, blocks)
    delay_ci = _delay_interval(delay_reps, delay, min(blocks, _onsets(data)), data, resolution_s)
    return LagFit(delay, time_constant, time_constant, delay_ci, t_ci, t_ci, coefficients, fitted,
                  *_quality(data, total), delay_reps, t_reps, t_reps, delays, profile)


def fit_rise_fall(data: LagData, start: LagFit, resolution_s: float,
                  seed: int = BOOTSTRAP_SEED) -> LagFit:
    """Delay, rise and fall constants, started from a symmetric fit; one basis row only."""
    if data.basis.shape[0] != 1:
        raise ValueError("the rise/fall model needs a single command basis row")
    objective = _Objective(data)
    x0 = np.array([start.delay_s, np.log(start.rise_s), np.log(start.fall_s)])
    simplex = x0 + np.array([[0, 0, 0], [resolution_s, 0, 0], [0, 0.05, 0], [0, 0, 0.05]])
    result = minimize(lambda p: objective.sse(p[0], np.exp(p[1]), np.exp(p[2])), x0,
                      method="Nelder-Mead", options=_simplex_options(simplex, objective, x0))
    delay = float(max(result.x[0], data.delay_min_s))
    rise, fall = float(np.exp(result.x[1])), float(np.exp(result.x[2]))
    total, coefficients, fitted = objective.solve(delay, rise, fall)

    def design_at(p: np.ndarray) -> np.ndarray:
        return objective.design(max(p[0], data.delay_min_s), np.exp(p[1]), np.exp(p[2]))

    replicates = _linearised_bootstrap(design_at, np.array([delay, np.log(rise), np.log(fall)]),
                                       coefficients, data, resolution_s, seed + 1)
    delay_reps = replicates[:, 0]
    rise_reps, fall_reps = np.exp(replicates[:, 1]), np.exp(replicates[:, 2])
    blocks = len(np.unique(data.block))
    delay_ci = _delay_interval(delay_reps, delay, min(blocks, _onsets(data)), data, resolution_s)
    return LagFit(delay, rise, fall, delay_ci,
                  percentile_interval(rise_reps, rise, blocks),
                  percentile_interval(fall_reps, fall, blocks), coefficients,
                  fitted, *_quality(data, total), delay_reps, rise_reps, fall_reps)


def _delay_interval(replicates: np.ndarray, delay: float, n_blocks: int, data: LagData,
                    resolution_s: float) -> tuple[float, float]:
    """Delay interval clipped at the search bound; at the bound itself it is
    [bound, bound + one sample]: the data say only that the delay is below one sample."""
    if delay <= data.delay_min_s + 1e-9:
        return data.delay_min_s, data.delay_min_s + resolution_s
    low, high = percentile_interval(replicates, delay, n_blocks)
    return max(low, data.delay_min_s), max(high, data.delay_min_s)


def step_directions(data: LagData) -> tuple[int, int]:
    """Numbers of upward and downward command changes (>= 1 % of the range) in the measured
    span; the rise/fall model needs both."""
    basis = data.basis[0]
    inside = (data.command_time_s >= data.measurement_time_s[0]) & (
        data.command_time_s <= data.measurement_time_s[-1])
    changes = np.diff(basis)[inside[1:]]
    threshold = 0.01 * max(float(np.ptp(basis)), 1e-12)
    return int(np.sum(changes >= threshold)), int(np.sum(changes <= -threshold))


def _onsets(data: LagData) -> int:
    """Command changes of at least 1 % of the command range inside the measured span: the
    independent pieces of information about the delay (its few-sample correction uses them)."""
    basis = data.basis[0]
    inside = (data.command_time_s >= data.measurement_time_s[0]) & (
        data.command_time_s <= data.measurement_time_s[-1])
    changes = np.abs(np.diff(basis))[inside[1:]]
    return int(np.sum(changes >= 0.01 * max(float(np.ptp(basis)), 1e-12)))


def _simplex_options(simplex: np.ndarray, objective: _Objective,
                     start: np.ndarray) -> dict[str, object]:
    """Nelder-Mead stopping rule: 1 µs / 1e-5 in log T, and SSE changes below 1e-9."""
    rise = np.exp(start[1])
    fall = np.exp(start[2]) if len(start) > 2 else rise
    scale = objective.sse(start[0], rise, fall)
    return {"initial_simplex": simplex, "xatol": 1e-6, "fatol": 1e-9 * scale,
            "maxiter": 100 * len(start)}


def _quality(data: LagData, total: float) -> tuple[float, float, int, int]:
    n = len(data.measurement)
    spread = float(np.sum((data.measurement - data.measurement.mean()) ** 2))
    r2 = 1 - total / spread if spread > 0 else float("nan")
    return float(np.sqrt(total / n)), r2, n, len(np.unique(data.block))


def _linearised_bootstrap(design_at: Callable[[np.ndarray], np.ndarray], nonlinear: np.ndarray,
                          coefficients: np.ndarray, data: LagData, resolution_s: float,
                          seed: int) -> np.ndarray:
    """Block-bootstrap replicates of (nonlinear, coefficients) by one Gauss-Newton step each.

    ``design_at(nonlinear)`` gives the design matrix; nonlinear parameters are the delay (s)
    then log time constants. Their Jacobian columns are central differences (delay step half
    the resolution, log T step 0.01); the linear ones are the design columns.
    """
    design = design_at(nonlinear)
    residual = data.measurement - design @ coefficients
    at_bound = nonlinear[0] <= data.delay_min_s + 1e-9
    columns = []
    for index in range(len(nonlinear)):
        if index == 0 and at_bound:
            columns.append(np.zeros(len(residual)))  # held at the bound, see below
            continue
        h = DELAY_STEP_FRACTION * resolution_s if index == 0 else 0.01
        up, down = nonlinear.copy(), nonlinear.copy()
        up[index] += h
        down[index] = max(down[index] - h, data.delay_min_s) if index == 0 else down[index] - h
        columns.append((design_at(up) - design_at(down)) @ coefficients
                       / (up[index] - down[index]))
    jacobian = np.column_stack([*columns, design])
    scale = np.sqrt(np.sum(jacobian**2, axis=0))
    scale[scale == 0] = 1.0
    if at_bound:  # a delay at its bound is not resampled: a zero column would be singular
        jacobian[:, 0] = 0.0
    jacobian = jacobian / scale
    starts = np.flatnonzero(np.r_[True, np.diff(data.block) != 0])
    p = jacobian.shape[1]
    outer = (jacobian[:, :, None] * jacobian[:, None, :]).reshape(len(jacobian), -1)
    jtj = np.add.reduceat(outer, starts, axis=0)
    jtr = np.add.reduceat(jacobian * residual[:, None], starts, axis=0)
    rng = np.random.default_rng(seed)
    n_blocks = len(starts)
    draws = rng.integers(0, n_blocks, size=(BOOTSTRAP_REPLICATES, n_blocks))
    weights = np.stack([np.bincount(row, minlength=n_blocks) for row in draws]).astype(float)
    normal = (weights @ jtj).reshape(-1, p, p) + 1e-12 * np.eye(p)
    if at_bound:
        normal[:, 0, 0] = 1.0
    delta = np.linalg.solve(normal, (weights @ jtr)[..., None])[..., 0] / scale
    # a replicate that leaves out every step of one kind cannot identify a constant: its
    # linearised step is meaningless, so it is dropped (NaN) rather than exponentiated
    degenerate = np.abs(delta[:, 1:len(nonlinear)]).max(axis=1) > MAX_LOG_STEP
    delta[degenerate] = np.nan
    return np.r_[nonlinear, coefficients][None, :] + delta
