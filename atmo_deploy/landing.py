"""One definition of a landing's outcome, shared by training evaluation, the benchmark and the
runtime's report.

A touchdown is the first control sample at which any wheel touches the ground (the base box
touching first is a belly landing and never a success). The touchdown speed is the downward
vertical speed at the last sample before contact (the impact velocity), in m/s, positive down.
A landing succeeds when the wheels touch down within :data:`SUCCESS_RADIUS_M` of the goal,
slower than :data:`MAX_TOUCHDOWN_SPEED_M_S`, and the episode was not terminated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SUCCESS_RADIUS_M = 0.4
MAX_TOUCHDOWN_SPEED_M_S = 1.0


@dataclass(frozen=True)
class LandingOutcome:
    """Per-episode landing metrics (arrays of shape (N,); NaN where there was no touchdown).

    Attributes:
        touched_down: a wheel touched the ground.
        belly_landing: the base touched the ground before any wheel did.
        touchdown_time_s: time of the first wheel contact (s).
        touchdown_tilt_rad: tilt at the first wheel contact (rad).
        touchdown_speed: downward vertical speed just before contact (m/s, positive down).
        touchdown_distance: xy distance to the goal at the first contact (m).
        final_distance: xy distance to the goal at the end of the episode (m).
        terminated: the episode ended early (envelope left, non-finite state).
        success: touched down on the wheels within the radius, slow enough, not terminated.
    """

    touched_down: np.ndarray
    belly_landing: np.ndarray
    touchdown_time_s: np.ndarray
    touchdown_tilt_rad: np.ndarray
    touchdown_speed: np.ndarray
    touchdown_distance: np.ndarray
    final_distance: np.ndarray
    terminated: np.ndarray
    success: np.ndarray


class TouchdownTracker:
    """Follows N episodes sample by sample and records their landing outcome.

    Call :meth:`update` once per control sample with arrays of shape (N,).
    """

    def __init__(self, num_episodes: int) -> None:
        n = num_episodes
        self._touched = np.zeros(n, dtype=bool)
        self._belly = np.zeros(n, dtype=bool)
        self._time = np.full(n, np.nan)
        self._tilt = np.full(n, np.nan)
        self._speed = np.full(n, np.nan)
        self._touch_distance = np.full(n, np.nan)
        self._final_distance = np.full(n, np.nan)
        self._terminated = np.zeros(n, dtype=bool)
        self._done = np.zeros(n, dtype=bool)
        self._previous_descent = np.zeros(n)

    def update(self, time_s: np.ndarray | float, wheel_contact: np.ndarray,
               base_contact: np.ndarray, tilt_rad: np.ndarray, vertical_velocity: np.ndarray,
               distance_xy: np.ndarray, terminated: np.ndarray | None = None) -> None:
        """Record one sample.

        Args:
            time_s: sample time (s), scalar or (N,).
            wheel_contact: any wheel touches the ground (bool).
            base_contact: the base box touches the ground (bool).
            tilt_rad: tilt angle (rad).
            vertical_velocity: vertical velocity (m/s, world z up; negative when descending).
            distance_xy: horizontal distance to the goal (m).
            terminated: the episode was terminated at this sample; later samples are ignored.
        """
        live = ~self._done
        time = np.broadcast_to(np.asarray(time_s, dtype=float), self._time.shape)
        wheel = np.asarray(wheel_contact, dtype=bool)
        base = np.asarray(base_contact, dtype=bool)
        self._belly |= live & ~self._touched & base & ~wheel
        first = live & ~self._touched & wheel
        self._time[first] = time[first]
        self._tilt[first] = np.asarray(tilt_rad)[first]
        self._speed[first] = self._previous_descent[first]
        self._touch_distance[first] = np.asarray(distance_xy)[first]
        self._touched |= first
        self._final_distance[live] = np.asarray(distance_xy)[live]
        self._previous_descent = np.where(live, -np.asarray(vertical_velocity, dtype=float),
                                          self._previous_descent)
        if terminated is not None:
            ended = live & np.asarray(terminated, dtype=bool)
            self._terminated |= ended
            self._done |= ended

    def outcome(self) -> LandingOutcome:
        """The outcome of every episode so far."""
        success = (
            self._touched
            & ~self._belly
            & ~self._terminated
            & (self._touch_distance < SUCCESS_RADIUS_M)
            & (self._speed <= MAX_TOUCHDOWN_SPEED_M_S)
        )
        return LandingOutcome(
            touched_down=self._touched.copy(),
            belly_landing=self._belly.copy(),
            touchdown_time_s=self._time.copy(),
            touchdown_tilt_rad=self._tilt.copy(),
            touchdown_speed=self._speed.copy(),
            touchdown_distance=self._touch_distance.copy(),
            final_distance=self._final_distance.copy(),
            terminated=self._terminated.copy(),
            success=success,
        )
