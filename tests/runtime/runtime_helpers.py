"""Helpers of the runtime tests: a model-based landing controller and the emulator process.

:class:`LandingPD` is a real :class:`atmo_deploy.control.Controller` (a geometric attitude PD
on the vehicle's own allocation, with a descent and tilt schedule); it flies the loop where a
test needs a controller other than the shipped policy (bad output, envelope).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.vehicle import Vehicle, allocation_matrix, load_model

REPO = Path(__file__).resolve().parents[2]
POLICY_DIR = REPO / "policies" / "atmo"
GRAVITY = 9.81


class LandingPD:
    """Descends onto the goal while tilting the arms to ``final_tilt_rad``.

    Args:
        vehicle: the vehicle flown.
        descent_m_s: commanded descent speed (m/s).
        final_tilt_rad: tilt the arms move to during the descent (rad).
    """

    name = "landing-pd"

    def __init__(self, vehicle: Vehicle, descent_m_s: float = 0.25,
                 final_tilt_rad: float = 1.15) -> None:
        model = load_model(vehicle)
        self.control_period = vehicle.simulation.control_period
        self.mass = float(np.sum(model.body_mass))
        self.tilts = np.linspace(0.0, np.pi / 2, 46)
        self.inverse = np.array([np.linalg.inv(allocation_matrix(model, t)) for t in self.tilts])
        self.inertia = np.array([0.09, 0.06, 0.12])
        self.descent = descent_m_s
        self.final_tilt = final_tilt_rad

    def reset(self) -> None:
        """Stateless."""

    def act(self, state: VehicleState) -> Command:
        """Thrust and torques from position and attitude errors, allocated at the tilt."""
        rotation = state.rotation_matrix
        position, velocity = state.position_enu, state.velocity_enu
        accel = np.zeros(3)
        accel[:2] = np.clip(2.0 * (state.goal_enu[:2] - position[:2]) - 2.5 * velocity[:2],
                            -2.0, 2.0)
        accel[2] = 3.0 * (-self.descent - velocity[2])
        force = self.mass * (accel + np.array([0.0, 0.0, GRAVITY]))
        b3 = rotation[:, 2]
        thrust = float(force @ b3)
        b3_desired = force / np.linalg.norm(force)
        error = rotation.T @ np.cross(b3, b3_desired)
        moments = self.inertia * (60.0 * error - 12.0 * state.rates_flu)
        moments[2] = self.inertia[2] * (-4.0 * state.rates_flu[2])
        k = int(np.clip(round(state.tilt_rad / self.tilts[1]), 0, len(self.tilts) - 1))
        motors = np.clip(self.inverse[k] @ np.array([thrust, *moments]), 0.0, 1.0)
        tilt_rate = 1.0 if state.tilt_rad < self.final_tilt else 0.0
        return Command(motors=motors, tilt_rate=tilt_rate)
