"""A cascaded PX4-like position controller for take-off, hold and land at tilt 0.

Position P -> velocity PI -> acceleration -> thrust vector and attitude setpoint -> attitude P
-> rate P -> torque -> motor commands through the allocation matrix of the model's rotor
geometry. The vertical and attitude loops also feed back the thrust and torque the motors are
estimated to produce (an internal first-order model with the vehicle's T_m), which places the
closed-loop poles despite ATMO's slow motors (T_m 0.15 s).

Frames: world ENU, body FLU (MuJoCo frames); see :mod:`atmo_deploy.frames`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from atmo_deploy.frames import quat_to_euler_zyx
from atmo_deploy.hil.rotations import conjugate, cross, from_matrix, multiply, rotation_matrix
from atmo_deploy.vehicle import (
    Vehicle,
    allocation_matrix,
    composite_inertia,
)

if TYPE_CHECKING:  # annotations only: the EKF (filterpy, ~1 s to import) loads with the emulator
    from atmo_deploy.hil.ekf import Estimate


@dataclass(frozen=True)
class ControllerGains:
    """Gains (SI). ``*_pole`` place the triple real pole of the lag-compensated loops (1/s)."""

    xy_position_p: float = 1.0
    """1/s, position error -> velocity setpoint."""
    xy_velocity_p: float = 3.0
    """1/s, velocity error -> acceleration."""
    xy_velocity_i: float = 0.5
    """1/s^2."""
    z_pole: float = 3.5
    z_integral: float = 4.0
    """1/s^3, on the height error."""
    attitude_pole: float = 9.0
    yaw_pole: float = 4.0
    attitude_integral: float = 3.0
    """1/s, on the rate error (relative to the rate gain)."""
    max_tilt_rad: float = math.radians(20.0)
    max_acceleration_z: float = 4.0
    """m/s^2, |vertical acceleration| limit."""


@dataclass(frozen=True)
class PositionSetpoint:
    """Target position (m, ENU), velocity and acceleration feed-forward (m/s, m/s^2, ENU) and
    yaw (rad, ENU about up)."""

    position_enu: np.ndarray
    velocity_enu: np.ndarray
    yaw_rad: float
    acceleration_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _triple_pole(pole: float, lag_s: float) -> tuple[float, float, float]:
    """Gains (K0 on angle, K1 on rate, K2 on produced effort) for (s + pole)^3 with a
    first-order actuator lag."""
    return pole**3 * lag_s, 3.0 * pole**2 * lag_s, 3.0 * pole * lag_s - 1.0


class PositionController:
    """The emulator's own flight controller (what PX4 would run in Position/Hold/Takeoff/Land).

    Args:
        vehicle: the vehicle (mass, motor time constant).
        model: its MuJoCo model with nominal actuator gains (for the allocation and inertia).
        gains: controller gains.
    """

    def __init__(self, vehicle: Vehicle, model: mujoco.MjModel,
                 gains: ControllerGains | None = None) -> None:
        self._gains = gains or ControllerGains()
        self._mass = vehicle.total_mass
        self._gravity = vehicle.simulation.gravity
        self._lag = vehicle.rotors.time_constant
        self._allocation = allocation_matrix(model, 0.0)
        self._allocation_inv = np.linalg.inv(self._allocation)
        self._inertia = composite_inertia(model, 0.0)
        g = self._gains
        self._z_gains = _triple_pole(g.z_pole, self._lag)
        self._att_gains = _triple_pole(g.attitude_pole, self._lag)
        self._yaw_gains = _triple_pole(g.yaw_pole, self._lag)
        axes = np.array([self._att_gains, self._att_gains, self._yaw_gains])  # roll, pitch, yaw
        self._attitude_p = axes[:, 0] / axes[:, 1]  # 1/s, angle error -> rate setpoint
        self._rate_p = axes[:, 1]  # 1/s, rate error -> angular acceleration
        self._effort_feedback = axes[:, 2]  # produced torque feedback (K2)
        self._gravity_vector = np.array([0.0, 0.0, self._gravity])
        self.hover_command = self.collective_to_command(self._mass * self._gravity)
        """Mean motor command (normalised) of a level hover."""
        self._motor_estimate = np.zeros(self._allocation.shape[1])
        self.reset_integrators()

    def collective_to_command(self, thrust_n: float) -> float:
        """Mean motor command (normalised) that produces ``thrust_n`` (N) with zero moments."""
        return float(np.mean(self._allocation_inv @ np.array([thrust_n, 0.0, 0.0, 0.0])))

    def reset_integrators(self) -> None:
        """Clear the integrators (on arming, on entering a mode, while landed)."""
        self._velocity_integral = np.zeros(3)
        self._z_integral = 0.0
        self._rate_integral = np.zeros(3)

    def track_applied(self, commands: np.ndarray, dt: float) -> None:
        """Advance the internal motor model with the commands applied for ``dt`` seconds
        (also while someone else flies, so a hand-over starts from the right state)."""
        alpha = 1.0 - math.exp(-dt / self._lag)
        self._motor_estimate += (np.asarray(commands) - self._motor_estimate) * alpha

    def compute(self, estimate: Estimate, setpoint: PositionSetpoint, dt: float,
                integrate_position: bool, integrate_attitude: bool,
                max_speed_xy: float) -> np.ndarray:
        """Motor commands in [0, 1] (PX4 order) for the next ``dt`` seconds.

        ``integrate_position`` and ``integrate_attitude`` enable the velocity/height and the
        rate integrators (off while landed, as PX4 does);
        ``max_speed_xy`` (m/s) limits the horizontal velocity setpoint (MPC_XY_VEL_MAX).
        """
        g = self._gains
        rotation = rotation_matrix(estimate.quat_enu_flu)
        produced = self._allocation @ self._motor_estimate
        body_z = rotation[:, 2]
        acceleration_now = body_z * (produced[0] / self._mass) - self._gravity_vector

        error = setpoint.position_enu - estimate.position_enu
        velocity_sp = setpoint.velocity_enu.copy()
        velocity_sp[0:2] += g.xy_position_p * error[0:2]
        speed = math.hypot(velocity_sp[0], velocity_sp[1])
        if speed > max_speed_xy:
            velocity_sp[0:2] *= max_speed_xy / speed
        velocity_error = velocity_sp - estimate.velocity_enu
        if integrate_position:
            self._velocity_integral[0:2] += velocity_error[0:2] * dt
            self._z_integral += error[2] * dt
        accel_sp = np.zeros(3)
        accel_sp[0:2] = g.xy_velocity_p * velocity_error[0:2] + g.xy_velocity_i * \
            self._velocity_integral[0:2]
        k0, k1, k2 = self._z_gains
        accel_sp[2] = (k0 * error[2] + k1 * velocity_error[2] - k2 * acceleration_now[2]
                       + (1.0 + k2) * setpoint.acceleration_enu[2]
                       + g.z_integral * self._z_integral)
        accel_sp[2] = min(max(accel_sp[2], -g.max_acceleration_z), g.max_acceleration_z)
        thrust_vector = self._mass * (accel_sp + self._gravity_vector)
        horizontal = math.hypot(thrust_vector[0], thrust_vector[1])
        max_horizontal = thrust_vector[2] * math.tan(g.max_tilt_rad)
        if horizontal > max_horizontal > 0.0:
            thrust_vector[0:2] *= max_horizontal / horizontal
        thrust_vector[2] = max(thrust_vector[2], 0.1 * self._mass * self._gravity)
        quat_sp = _attitude_from_thrust(thrust_vector, setpoint.yaw_rad)
        collective = float(thrust_vector @ body_z)

        torque = self._attitude_torque(estimate, quat_sp, produced[1:4], dt, integrate_attitude)
        commands = self._allocation_inv @ np.concatenate([[collective], torque])
        return np.clip(commands, 0.0, 1.0)

    def _attitude_torque(self, estimate: Estimate, quat_sp: np.ndarray, produced: np.ndarray,
                         dt: float, integrate: bool) -> np.ndarray:
        q = estimate.quat_enu_flu
        error_quat = multiply(conjugate(q), quat_sp)
        angle_error = 2.0 * math.copysign(1.0, error_quat[0]) * error_quat[1:4]
        rates = estimate.rates_flu
        rate_error = self._attitude_p * angle_error - rates
        if integrate:
            self._rate_integral += rate_error * dt
        angular_accel = self._rate_p * (rate_error
                                        + self._gains.attitude_integral * self._rate_integral)
        inertia = self._inertia
        return (inertia @ angular_accel - self._effort_feedback * produced
                + cross(rates, inertia @ rates))


def _attitude_from_thrust(thrust_enu: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Attitude (w, x, y, z, FLU -> ENU) whose body z is along ``thrust_enu`` with ``yaw_rad``."""
    z_axis = thrust_enu / np.linalg.norm(thrust_enu)
    heading = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_axis = cross(z_axis, heading)
    y_axis /= np.linalg.norm(y_axis)
    x_axis = cross(y_axis, z_axis)
    return from_matrix(np.array([x_axis, y_axis, z_axis]).T)


def yaw_of(quat_enu_flu: np.ndarray) -> float:
    """Heading (rad, ENU about up, 0 = body x towards east) of a FLU -> ENU quaternion."""
    return float(quat_to_euler_zyx(quat_enu_flu)[2])
