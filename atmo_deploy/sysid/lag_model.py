"""Delayed first-order motor lag, solved exactly on arbitrary time grids.

Model: the commanded (normalised) thrust ``g(t)`` is held piecewise constant from each command
time; the motor sees it ``delay`` seconds later and its thrust ``x`` follows
``dx/dt = (g(t - delay) - x) / T`` with ``T = T_rise`` while ``g > x`` and ``T_fall`` otherwise.
Between events the solution is exact (zero-order-hold discretisation,
``x_{k+1} = a_k x_k + (1 - a_k) g_k`` with ``a_k = exp(-dt_k / T)`` recomputed per interval).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_BLOCK_DECAY = 200.0  # restart the scaled cumulative sum before exp() leaves float range


@dataclass(frozen=True)
class EventGrid:
    """Measurement times merged with delayed command times (depends on the delay only).

    ``interval_s[k]`` is the length of interval k, ``held_index[k]`` the command held during it
    (-1 = before the first command), ``query[k]`` the grid point of measurement k.
    """

    interval_s: np.ndarray
    held_index: np.ndarray
    query: np.ndarray


def event_grid(command_time_s: np.ndarray, delay_s: float,
               measurement_time_s: np.ndarray) -> EventGrid:
    """Merge delayed command times and measurement times (both sorted ascending, s)."""
    applied = command_time_s + delay_s
    times = np.concatenate([applied, measurement_time_s])
    order = np.argsort(times, kind="stable")
    merged = times[order]
    is_query = order >= len(applied)
    query = np.flatnonzero(is_query)
    held = np.searchsorted(applied, merged[:-1], side="right") - 1
    return EventGrid(np.diff(merged), held, query)


def lagged_response(grid: EventGrid, command: np.ndarray, time_constant_rise_s: float,
                    time_constant_fall_s: float, initial: float | None = None) -> np.ndarray:
    """Motor state at the measurement times for one command sequence.

    Args:
        grid: from :func:`event_grid`.
        command: commanded value per command time (any unit; the state has the same unit).
        time_constant_rise_s: T while the command exceeds the state (s).
        time_constant_fall_s: T while the command is below the state (s).
        initial: state before the first command (default: the first command, i.e. settled).

    Returns:
        state at each measurement time.
    """
    start = float(command[0]) if initial is None else initial
    held = np.where(grid.held_index >= 0, command[np.maximum(grid.held_index, 0)], start)
    if time_constant_rise_s == time_constant_fall_s:
        states = _linear_recursion(grid.interval_s / time_constant_rise_s, held, start)
        return states[grid.query]
    decay_rise = grid.interval_s / time_constant_rise_s
    decay_fall = grid.interval_s / time_constant_fall_s
    middle = np.sqrt(time_constant_rise_s * time_constant_fall_s)
    states = _linear_recursion(grid.interval_s / middle, held, start)
    tolerance = 1e-9 * max(float(np.max(np.abs(held))), 1e-12)
    rising = held > states[:-1]
    for _ in range(20):
        states = _linear_recursion(np.where(rising, decay_rise, decay_fall), held, start)
        gap = held - states[:-1]
        # where command and state coincide the direction does not matter: keep it
        now_rising = np.where(np.abs(gap) <= tolerance, rising, gap > 0)
        if np.array_equal(now_rising, rising):
            break
        rising = now_rising
    return states[grid.query]


def lagged_responses(grid: EventGrid, commands: np.ndarray, time_constant_s: float) -> np.ndarray:
    """Symmetric lag of several command sequences at once (rows of ``commands``), each
    starting settled at its first value. Returns rows x measurements."""
    commands = np.atleast_2d(commands)
    start = commands[:, 0]
    index = np.maximum(grid.held_index, 0)
    held = np.where(grid.held_index >= 0, commands[:, index], start[:, None])
    states = _linear_recursion(grid.interval_s / time_constant_s, held, start)
    return states[:, grid.query]


def _linear_recursion(decay: np.ndarray, held: np.ndarray,
                      initial: float | np.ndarray) -> np.ndarray:
    """x_{k+1} = e^{-d_k} x_k + (1 - e^{-d_k}) u_k for all k, vectorised (returns K + 1).

    ``held`` may be 1-D (K) or 2-D (rows x K, one sequence per row, same decay).
    """
    decay = np.minimum(decay, 50.0)  # e^-50: settled; keeps exp() finite across long gaps
    cumulative = np.concatenate([[0.0], np.cumsum(decay)])
    held = np.asarray(held, dtype=float)
    states = np.empty((*held.shape[:-1], len(decay) + 1))
    states[..., 0] = initial
    start = 0
    while start < len(decay):
        stop = int(np.searchsorted(cumulative, cumulative[start] + _BLOCK_DECAY, side="right"))
        stop = min(max(stop, start + 2), len(decay) + 1)
        growth = np.exp(cumulative[start:stop] - cumulative[start])
        increments = (growth[1:] - growth[:-1]) * held[..., start:stop - 1]
        scaled = np.cumsum(increments, axis=-1)
        states[..., start + 1:stop] = (states[..., start:start + 1] + scaled) / growth[1:]
        start = stop - 1
    return states
