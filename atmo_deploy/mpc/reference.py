"""The MPC's references: the descent trajectory and the tilt rule (released simulation MPC).

Descent (after ``traj_descent_time`` in the released code, atmo-robot.md section 7): hold the
goal's xy, descend at a constant speed v from the height at engagement (at most ``max_height``),
zero attitude and rates, the yaw at engagement; ``z_ref`` is NED relative to the goal, so 0 is
the ground, and ``vz_ref = v`` while the reference moves. One departure: the released reference
is indexed by time, ``clip(z0 + v t, -2, 0)``; from 1.25 m it reaches the wheels' touchdown
height in about 2.2 s, before the arms can reach the flight tilt (50 deg takes 2.2 s at pi/8
rad/s), so the wheels touch at about 45 deg. Here the reference height pauses at
``pause_height_m`` (0.45 m, just above z*) until the tilt has reached the flight tilt, then
continues down.

Tilt: full rate towards the drive configuration while the tilt is below the flight limit (50 deg)
or the base is below the transition height z*, else hold. Once the wheels are on the ground the
thrust is cut.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atmo_deploy.mpc.model import NX


@dataclass(frozen=True)
class ReferenceConfig:
    """Descent and tilt reference.

    Attributes:
        descent_speed_m_s: v, downward speed of the descent reference (m/s).
        max_height_m: the descent reference starts at most this high (m above the goal; the
            released reference is clipped at z = -2 m).
        flight_tilt_rad: tilt (rad) the arms go to in flight, before the transition height.
        grounded_clearance_m: once the lowest wheel point is less than this height above the
            ground (m) the robot counts as grounded and the motors are commanded to 0 for the
            rest of the flight (the hardware MPC's "grounded" test, wheel-ground < 0.03 m).
        pause_height_m: height (m above the goal) at which the descent reference waits until the
            tilt has reached the flight tilt.
    """

    descent_speed_m_s: float = 0.5
    max_height_m: float = 2.0
    flight_tilt_rad: float = float(np.radians(50.0))
    grounded_clearance_m: float = 0.03
    pause_height_m: float = 0.45


def tilt_rate_command(config: ReferenceConfig, tilt_rad: float, height_m: float,
                      transition_height_m: float) -> float:
    """Tilt rate fraction in [0, 1]: 1 below the flight tilt or below the transition height."""
    return 1.0 if tilt_rad < config.flight_tilt_rad or height_m < transition_height_m else 0.0


def predicted_tilt(config: ReferenceConfig, tilt_rad: float, heights_m: np.ndarray,
                   interval_s: float, rate_limit_rad_s: float, max_tilt_rad: float,
                   transition_height_m: float) -> np.ndarray:
    """Tilt (rad) at each node when the tilt rule runs along predicted heights (K,) -> (K,).

    Within an interval the rule is evaluated at its start; the tilt reaches the flight tilt
    exactly rather than overshooting it (the real rule would stop within one control period).
    """
    tilts = np.empty(len(heights_m))
    tilt = tilt_rad
    for k, height in enumerate(heights_m):
        tilts[k] = tilt
        if tilt_rate_command(config, tilt, height, transition_height_m) > 0.0:
            limit = max_tilt_rad if height < transition_height_m else config.flight_tilt_rad
            tilt = min(tilt + rate_limit_rad_s * interval_s, limit)
    return tilts


class DescentReference:
    """The descent reference: a reference height that moves down at the descent speed.

    It starts at the height at engagement and pauses at the transition height while the tilt is
    below the flight tilt (see the module docstring), so the arms are at the flight tilt when
    the near-ground phase begins.
    """

    def __init__(self, config: ReferenceConfig) -> None:
        self.config = config
        self._height_m = 0.0
        self._time_s = 0.0
        self._yaw_rad = 0.0

    def start(self, time_s: float, height_m: float, yaw_rad: float) -> None:
        """Engage at ``time_s`` (s) at ``height_m`` (m above the goal) with yaw ``yaw_rad``."""
        self._time_s = time_s
        self._height_m = min(height_m, self.config.max_height_m)
        self._yaw_rad = yaw_rad

    @property
    def yaw_rad(self) -> float:
        """Yaw reference (rad, NED)."""
        return self._yaw_rad

    def _advance(self, height_m: float, tilt_rad: float, duration_s: float) -> float:
        floor = self.config.pause_height_m if tilt_rad < self.config.flight_tilt_rad else 0.0
        if height_m <= floor:
            return height_m
        return max(height_m - self.config.descent_speed_m_s * duration_s, floor)

    def states(self, time_s: float, tilts_rad: np.ndarray, interval_s: float) -> np.ndarray:
        """Reference states (K, 12) at ``time_s`` (s) and the K - 1 following nodes.

        Args:
            time_s: current time (s); the reference height advances from the previous call.
            tilts_rad: predicted tilt at each node (K,) (rad).
            interval_s: time between nodes (s).
        """
        self._height_m = self._advance(self._height_m, tilts_rad[0], time_s - self._time_s)
        self._time_s = time_s
        count = len(tilts_rad)
        heights = np.empty(count + 1)  # one node beyond the horizon tells whether the last moves
        heights[0] = self._height_m
        for k in range(count):
            heights[k + 1] = self._advance(heights[k], tilts_rad[k], interval_s)
        moving = heights[1:] < heights[:-1]
        ref = np.zeros((count, NX))
        ref[:, 2] = -heights[:count]
        ref[:, 3] = self._yaw_rad
        ref[:, 8] = np.where(moving, self.config.descent_speed_m_s, 0.0)
        return ref
