"""The controller seam: what every controller (RL policy, MPC, ...) consumes and produces.

The runtime (``atmo-deploy fly``), the benchmark and evaluation all drive a
:class:`Controller` with :class:`VehicleState` in the model's frames (world ENU, body FLU) and
send the :class:`Command` it returns. Frame conversion from MAVLink happens before, in
:mod:`atmo_deploy.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from atmo_deploy.frames import quat_to_matrix


@dataclass(frozen=True)
class VehicleState:
    """One estimate of the vehicle's state, in the model's frames.

    Attributes:
        time_s: vehicle time of the sample (s).
        position_enu: base COM position (m, world ENU, z up, ground at z = 0).
        quat_enu_flu: attitude, FLU body -> ENU world, (w, x, y, z).
        velocity_enu: base COM linear velocity (m/s, world ENU).
        rates_flu: body angular velocity (rad/s, body FLU).
        tilt_rad: arm tilt angle (rad), 0 = quadrotor, pi/2 = drive.
        goal_enu: landing goal (m, world ENU; z = 0 on the ground).
    """

    time_s: float
    position_enu: np.ndarray
    quat_enu_flu: np.ndarray
    velocity_enu: np.ndarray
    rates_flu: np.ndarray
    tilt_rad: float
    goal_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def rotation_matrix(self) -> np.ndarray:
        """Body FLU -> world ENU rotation matrix (3x3)."""
        return quat_to_matrix(self.quat_enu_flu)


@dataclass(frozen=True)
class Command:
    """One actuator command.

    Attributes:
        motors: normalised thrust commands in [0, 1], PX4 motor order (FR, RL, FL, RR).
        tilt_rate: commanded tilt rate as a fraction of the rate limit, in [-1, 1]
            (+ = towards drive configuration).
    """

    motors: np.ndarray
    tilt_rate: float

    def is_valid(self) -> bool:
        """True when all values are finite and within their ranges."""
        motors = np.asarray(self.motors, dtype=float)
        return bool(
            motors.shape == (4,)
            and np.all(np.isfinite(motors))
            and np.isfinite(self.tilt_rate)
            and np.all((motors >= 0.0) & (motors <= 1.0))
            and -1.0 <= self.tilt_rate <= 1.0
        )


class Controller(Protocol):
    """A controller that flies ATMO at a fixed period."""

    name: str
    control_period: float  # s

    def reset(self) -> None:
        """Forget all internal state (action history, warm starts) before a new flight."""

    def act(self, state: VehicleState) -> Command:
        """The command to apply for the next control period, given the latest state."""
