"""The MPC's prediction model of ATMO: a rigid body whose shape is set by the tilt angle.

This is the one allowed second model of the robot. It is built from the same
:class:`~atmo_deploy.vehicle.Vehicle` parameters as the MuJoCo model (seven inertial components:
base, two arms, four propellers) and ``tests/mpc/test_mpc_model.py`` holds it against MuJoCo.

Frames and state follow the paper's MPC (atmo-robot.md section 7): world **NED**, body **FRD**,
ZYX Euler angles, reference point B = the base's centre of mass (the point MuJoCo's free joint
and the motion-capture pose describe)::

    x = [x, y, z, psi, theta, phi_roll, vx, vy, vz, wx, wy, wz]   (m, rad, m/s NED, rad/s FRD)
    u = [u1, u2, u3, u4]                                          (normalised thrust, PX4 order)

The tilt angle ``tilt`` (rad) is a parameter, as in the paper: for a fixed tilt the robot is one
rigid body with a tilt-dependent centre of mass, inertia and rotor geometry; the arms' motion
(``d tilt / dt``) is not modelled. Motors are instantaneous (thrust = c_T u), as in the paper,
unless ``motor_lag`` adds their first-order lag as four more states (a departure, off by
default).
The equations are Newton-Euler about the composite centre of mass C, written for the motion of
B (equivalent to the paper's M(x, tilt)^-1 (S^T u - b - g) form)::

    omega_dot = I_C^-1 (tau_C - omega x I_C omega)
    a_B       = R F / m + g e_z - R (omega_dot x c + omega x (omega x c))

with c = C - B in body axes and tau_C the moment about C.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from atmo_deploy.vehicle import MOTOR_LAYOUT, NUM_ROTORS, Vehicle

NX = 12  # state size
NU = NUM_ROTORS  # input size
# Sign of body y (FRD) of each arm; the right arm rotates +tilt about body x, the left -tilt.
_ARM_SIDE = {"armr": 1.0, "arml": -1.0}


def _rot_x(angle: ca.SX) -> ca.SX:
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def _inertia_matrix(values: tuple[float, ...]) -> np.ndarray:
    ixx, iyy, izz, ixy, ixz, iyz = values
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _point_mass_inertia(offset: ca.SX, mass: float) -> ca.SX:
    return mass * (ca.dot(offset, offset) * ca.SX.eye(3) - offset @ offset.T)


@dataclass(frozen=True)
class BodyGeometry:
    """Symbolic (CasADi SX) shape of the robot at one tilt angle, body FRD, origin B.

    Attributes:
        mass: total mass (kg).
        com: composite centre of mass C relative to B (m, 3x1).
        inertia: composite inertia about C (kg m^2, 3x3).
        rotor_positions: rotor centres relative to B (m, 3x4, one column per PX4 motor).
        thrust_axes: unit thrust directions (3x4).
        thrust_coefficients: thrust at full command per motor (N), c_T x efficiency.
        yaw_coefficients: signed reaction-torque arm per motor (m): the reaction torque is
            ``yaw_coefficients[i] x thrust_i x thrust_axes[:, i]``.
    """

    mass: float
    com: ca.SX
    inertia: ca.SX
    rotor_positions: ca.SX
    thrust_axes: ca.SX
    thrust_coefficients: np.ndarray
    yaw_coefficients: np.ndarray


def body_geometry(vehicle: Vehicle, tilt: ca.SX) -> BodyGeometry:
    """The composite rigid body of ``vehicle`` at tilt ``tilt`` (rad, symbolic or float)."""
    mass, geometry = vehicle.mass, vehicle.geometry
    base_inertia = _inertia_matrix(mass.base_inertia)
    rotor_inertia = np.diag(mass.rotor_inertia)
    # Bodies as (mass, position rel. B, inertia about own COM in body axes).
    bodies: list[tuple[float, ca.SX, ca.SX]] = [(mass.base_mass, ca.SX.zeros(3), base_inertia)]
    positions, axes = [], []
    px, py, pz = geometry.pivot_offset
    for side in _ARM_SIDE.values():
        rotation = _rot_x(side * tilt)
        pivot = ca.DM([px, side * py, pz])
        cx, cy, cz = geometry.arm_com_offset
        ixx, iyy, izz, ixy, ixz, iyz = mass.arm_inertia
        arm_inertia = _inertia_matrix((ixx, iyy, izz, side * ixy, ixz, side * iyz))
        bodies.append((mass.arm_mass, pivot + rotation @ ca.DM([cx, side * cy, cz]),
                       rotation @ arm_inertia @ rotation.T))
    for motor_arm, front, _ in MOTOR_LAYOUT:
        side = _ARM_SIDE[motor_arm]
        rotation = _rot_x(side * tilt)
        rx, ry, rz = geometry.rotor_offset
        position = ca.DM([px, side * py, pz]) + rotation @ ca.DM([front * rx, side * ry, rz])
        positions.append(position)
        axes.append(rotation @ ca.DM([0.0, 0.0, -1.0]))
        bodies.append((mass.rotor_mass, position, rotation @ rotor_inertia @ rotation.T))
    total = sum(b[0] for b in bodies)
    com = sum((b[0] * b[1] for b in bodies), ca.SX.zeros(3)) / total
    inertia = sum((b[2] + _point_mass_inertia(b[1] - com, b[0]) for b in bodies), ca.SX.zeros(3, 3))
    spins = np.array([spin for _, _, spin in MOTOR_LAYOUT], dtype=float)
    return BodyGeometry(
        mass=float(total),
        com=com,
        inertia=inertia,
        rotor_positions=ca.horzcat(*positions),
        thrust_axes=ca.horzcat(*axes),
        thrust_coefficients=np.asarray(vehicle.effective_thrust_coefficient, dtype=float),
        yaw_coefficients=-spins * np.asarray(vehicle.rotors.moment_coefficient, dtype=float),
    )


def _euler_rotation(psi: ca.SX, theta: ca.SX, phi: ca.SX) -> ca.SX:
    """Body FRD -> world NED rotation R_z(psi) R_y(theta) R_x(phi)."""
    cps, sps = ca.cos(psi), ca.sin(psi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    cph, sph = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(
        ca.horzcat(cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps),
        ca.horzcat(cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps),
        ca.horzcat(-sth, sph * cth, cph * cth),
    )


class PredictionModel:
    """Continuous dynamics, the shooting integrator and its linearisation, as CasADi functions.

    Args:
        vehicle: the vehicle whose parameters define the model.
        interval_s: shooting interval (s) of :attr:`step` and :attr:`linearised`.
        integrator_steps: RK4 steps per shooting interval.
        compile_linearisation: JIT-compile :attr:`linearised` with the system C compiler
            (CasADi ``shell`` compiler, -O2): about 1 s once, then about 7 times faster than
            CasADi's virtual machine. When no compiler works it warns and keeps the virtual
            machine; :attr:`compiled` says which.
        motor_lag: predict the motors' first-order lag (the vehicle's T_m): the state grows by
            the four filtered commands (``x[12:16]``, normalised) with
            ``d/dt x[12:16] = (u - x[12:16]) / T_m`` and thrust ``c_T x[12:16]``. False (the
            paper): thrust ``c_T u`` at once.

    Attributes:
        nx: state size, 12 or 16 with ``motor_lag``.
        dynamics: ``f(x, u, tilt) -> x_dot``.
        wrench: ``S(tilt) -> 6x4``: per motor (column) the body force (N, FRD) and the moment
            about B (N m, FRD) at unit command; with zero attitude its transpose is the paper's
            S matrix (rows per motor: world force | body moment).
        step: ``F(x, u, tilt) -> x_next`` over one shooting interval.
        linearised: ``(x, u, tilt) -> (x_next, A, B)`` with A = dF/dx, B = dF/du.
        compiled: :attr:`linearised` is JIT-compiled native code.
        mass: total mass (kg).
    """

    def __init__(self, vehicle: Vehicle, interval_s: float, integrator_steps: int = 1,
                 compile_linearisation: bool = False, motor_lag: bool = False) -> None:
        self.vehicle = vehicle
        self.interval_s = interval_s
        self.gravity = vehicle.simulation.gravity
        self.nx = NX + NU if motor_lag else NX
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", NU)
        tilt = ca.SX.sym("tilt")
        shape = body_geometry(vehicle, tilt)
        self.mass = shape.mass
        wrench_columns = []
        for i in range(NU):
            axis = shape.thrust_axes[:, i]
            moment = ca.cross(shape.rotor_positions[:, i], axis) + shape.yaw_coefficients[i] * axis
            wrench_columns.append(ca.vertcat(axis, moment) * shape.thrust_coefficients[i])
        wrench = ca.horzcat(*wrench_columns)
        self.wrench = ca.Function("wrench", [tilt], [wrench])
        thrust_command = x[NX:] if motor_lag else u
        force, moment_b = wrench[:3, :] @ thrust_command, wrench[3:, :] @ thrust_command
        x_dot = self._derivative(x, force, moment_b, shape)
        if motor_lag:
            x_dot = ca.vertcat(x_dot, (u - x[NX:]) / vehicle.rotors.time_constant)
        self.dynamics = ca.Function("atmo_dynamics", [x, u, tilt], [x_dot],
                                    ["x", "u", "tilt"], ["x_dot"])
        self.step = self._integrator(interval_s, integrator_steps)
        x_next = self.step(x, u, tilt)
        outputs = [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u)]
        self.compiled = False
        if compile_linearisation:
            # Source and library go to the system temp directory, not the working directory.
            jit = {"jit": True, "compiler": "shell", "jit_name": "atmo_mpc_linearised",
                   "jit_options": {"flags": ["-O2"],
                                   "directory": tempfile.gettempdir() + os.sep}}
            try:
                self.linearised = ca.Function("atmo_linearised", [x, u, tilt], outputs,
                                              ["x", "u", "tilt"], ["x_next", "A", "B"], jit)
                self.compiled = True
            except RuntimeError as error:
                warnings.warn(f"MPC linearisation not compiled ({error}); using CasADi's "
                              "virtual machine, slower", RuntimeWarning, stacklevel=2)
        if not self.compiled:
            self.linearised = ca.Function("atmo_linearised", [x, u, tilt], outputs,
                                          ["x", "u", "tilt"], ["x_next", "A", "B"])
        rigid = ca.SX.sym("x", NX)
        self._clearance = ca.Function("wheel_clearance", [rigid, tilt],
                                      [self._wheel_clearance(rigid, shape, vehicle)])
        vertical = -ca.sum2(wrench[2, :])  # upward force at unit command on all motors (N)
        self._hover = ca.Function("hover", [tilt], [self.mass * self.gravity / vertical])

    def _derivative(self, x: ca.SX, force: ca.SX, moment_b: ca.SX, shape: BodyGeometry) -> ca.SX:
        velocity, omega = x[6:9], x[9:12]
        psi, theta, phi = x[3], x[4], x[5]
        rotation = _euler_rotation(psi, theta, phi)
        com, inertia = shape.com, shape.inertia
        moment_c = moment_b - ca.cross(com, force)
        omega_dot = ca.solve(inertia, moment_c - ca.cross(omega, inertia @ omega))
        accel_com = rotation @ force / shape.mass + ca.DM([0.0, 0.0, self.gravity])
        accel_b = accel_com - rotation @ (
            ca.cross(omega_dot, com) + ca.cross(omega, ca.cross(omega, com)))
        p, q, r = omega[0], omega[1], omega[2]
        phi_dot = p + ca.tan(theta) * (ca.sin(phi) * q + ca.cos(phi) * r)
        theta_dot = ca.cos(phi) * q - ca.sin(phi) * r
        psi_dot = (ca.sin(phi) * q + ca.cos(phi) * r) / ca.cos(theta)
        return ca.vertcat(velocity, psi_dot, theta_dot, phi_dot, accel_b, omega_dot)

    @staticmethod
    def _wheel_clearance(x: ca.SX, shape: BodyGeometry, vehicle: Vehicle) -> ca.SX:
        down = _euler_rotation(x[3], x[4], x[5])[2, :]  # world z (down) of the body axes
        radius, half_width = vehicle.geometry.wheel_radius, vehicle.geometry.wheel_half_width
        lowest = []
        for i in range(NU):
            axis_z = down @ shape.thrust_axes[:, i]
            lowest.append(x[2] + down @ shape.rotor_positions[:, i]
                          + radius * ca.sqrt(ca.fmax(1.0 - axis_z**2, 0.0))
                          + half_width * ca.fabs(axis_z))
        return -ca.mmax(ca.vertcat(*lowest))

    def _integrator(self, interval_s: float, steps: int) -> ca.Function:
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", NU)
        tilt = ca.SX.sym("tilt")
        h = interval_s / steps
        state = x
        for _ in range(steps):
            k1 = self.dynamics(state, u, tilt)
            k2 = self.dynamics(state + h / 2 * k1, u, tilt)
            k3 = self.dynamics(state + h / 2 * k2, u, tilt)
            k4 = self.dynamics(state + h * k3, u, tilt)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("atmo_rk4", [x, u, tilt], [state], ["x", "u", "tilt"], ["x_next"])

    def wheel_clearance(self, state: np.ndarray, tilt_rad: float) -> float:
        """Height (m) of the lowest wheel point above the goal's ground plane (z = 0 NED).

        The wheels are cylinders (the vehicle's wheel radius and half width) centred on the
        rotors, coaxial with them; ``state`` is the MPC state (its first 12 entries), with z
        relative to the goal.
        """
        return float(self._clearance(state[:NX], tilt_rad))

    def hover_command(self, tilt_rad: float) -> float:
        """Equal command on all motors whose vertical thrust equals the weight at ``tilt_rad``
        (rad), level; may exceed 1 (beyond about 61 deg). The warm start and the failsafe use it.
        """
        return float(self._hover(tilt_rad))

    def composite(self, tilt_rad: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Mass (kg), centre of mass rel. B (m, FRD) and inertia about it (kg m^2, FRD)."""
        shape = body_geometry(self.vehicle, ca.SX(tilt_rad))
        com = np.array(ca.DM(ca.evalf(shape.com))).ravel()
        inertia = np.array(ca.DM(ca.evalf(shape.inertia)))
        return shape.mass, com, inertia
