"""The emulated airframe: ATMO's MuJoCo model with pushes and rotor faults from a scenario.

Frames are MuJoCo's: world ENU, body FLU. Time is kept in integer microseconds of vehicle time
so that sensor and telemetry schedules never drift.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from atmo_deploy.frames import (
    frd_to_flu,
    ned_to_enu,
    quat_to_matrix,
)
from atmo_deploy.hil.scenario import Push, Scenario
from atmo_deploy.vehicle import ModelIndex, Vehicle, load_model

#: Height (m) of the base above the ground at spawn: just above where it rests at tilt 0.
SPAWN_HEIGHT_M = 0.075
#: Offset of the "found" count in a contact sensor's (found, fx, fy, fz) block.
_CONTACT_FOUND = 0


def push_world_wrench(push: Push, rotation_body_to_world: np.ndarray) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Force (N) and torque (N m) of ``push`` in the world ENU frame for a base attitude."""
    force = np.asarray(push.force_n, float)
    torque = np.asarray(push.torque_nm, float)
    if push.frame == "body_frd":
        force, torque = frd_to_flu(force), frd_to_flu(torque)
    if push.frame in ("body_frd", "body_flu"):
        return rotation_body_to_world @ force, rotation_body_to_world @ torque
    if push.frame == "world_ned":
        return ned_to_enu(force), ned_to_enu(torque)
    return force, torque


class AirframePhysics:
    """MuJoCo simulation of the vehicle with the scenario's physical faults.

    Args:
        vehicle: the vehicle (the scenario may override its motor time constant).
        scenario: pushes, rotor faults, motor time constant.
    """

    def __init__(self, vehicle: Vehicle, scenario: Scenario) -> None:
        if scenario.motor_time_constant_s is not None:
            vehicle = vehicle.replace(rotors={"time_constant": scenario.motor_time_constant_s})
        self.vehicle = vehicle
        self.model = load_model(vehicle, SPAWN_HEIGHT_M)
        self.data = mujoco.MjData(self.model)
        self.index = ModelIndex.of(self.model)
        self.dt_us = round(self.model.opt.timestep * 1e6)
        self.time_us = 0
        self._motors = list(self.index.motor_actuators)
        self._motor_act = list(self.index.motor_act)
        self._nominal_gain = self.model.actuator_gainprm[self._motors, 0].copy()
        self._inverse_thrust_coefficient = 1.0 / np.asarray(vehicle.rotors.thrust_coefficient)
        self._pushes = scenario.pushes
        self._faults = sorted(scenario.rotor_faults, key=lambda f: f.time_s)
        self._fault_index = 0
        self._next_fault_us: float = 0
        self.efficiency = np.ones(len(self._motors))
        self.applied_motors = np.zeros(len(self._motors))
        self.applied_tilt_rate = 0.0
        self.applied_since_us = 0
        mujoco.mj_forward(self.model, self.data)
        self.sensors_now = self.data.sensordata.copy()
        self.sensors_before = self.sensors_now.copy()

    @property
    def time_s(self) -> float:
        """Vehicle time (s)."""
        return self.time_us * 1e-6

    def step(self, motor_commands: np.ndarray, tilt_rate: float) -> None:
        """Apply finite commands (normalised, PX4 order; tilt-rate fraction in [-1, 1]) for one
        step.

        After the call ``sensors_now`` holds the sensor readings at the start of the step
        (MuJoCo evaluates sensors before integrating) and ``sensors_before`` the previous ones.
        """
        if self.time_us >= self._next_fault_us:
            self._apply_faults()
        data = self.data
        motors = np.clip(motor_commands, 0.0, 1.0)
        if not np.array_equal(motors, self.applied_motors):
            self.applied_since_us = self.time_us
        self.applied_motors = motors
        self.applied_tilt_rate = min(max(float(tilt_rate), -1.0), 1.0)
        data.ctrl[self._motors] = self.applied_motors
        data.ctrl[self.index.tilt_actuator] = self.applied_tilt_rate
        if self._pushes:
            self._apply_pushes()
        mujoco.mj_step(self.model, data)
        self.sensors_before = self.sensors_now
        self.sensors_now = data.sensordata.copy()
        self.time_us += self.dt_us

    def _apply_faults(self) -> None:
        while (self._fault_index < len(self._faults)
               and self._faults[self._fault_index].time_s * 1e6 <= self.time_us):
            fault = self._faults[self._fault_index]
            self.efficiency = np.asarray(fault.efficiency, float)
            self.model.actuator_gainprm[self._motors, 0] = self._nominal_gain * self.efficiency
            self._fault_index += 1
        self._next_fault_us = (round(self._faults[self._fault_index].time_s * 1e6)
                               if self._fault_index < len(self._faults) else math.inf)

    def _apply_pushes(self) -> None:
        wrench = self.data.xfrc_applied[self.index.base_body]
        wrench[:] = 0.0
        now = self.time_us * 1e-6
        rotation = None
        for push in self._pushes:
            if push.time_s <= now < push.time_s + push.duration_s:
                if rotation is None:
                    rotation = quat_to_matrix(self.quat_enu_flu)
                force, torque = push_world_wrench(push, rotation)
                wrench[0:3] += force
                wrench[3:6] += torque

    @property
    def position_enu(self) -> np.ndarray:
        """True base position (m, ENU)."""
        start = self.index.root_qpos.start
        return self.data.qpos[start:start + 3].copy()

    @property
    def quat_enu_flu(self) -> np.ndarray:
        """True base attitude (w, x, y, z, FLU -> ENU)."""
        start = self.index.root_qpos.start
        return self.data.qpos[start + 3:start + 7].copy()

    @property
    def velocity_enu(self) -> np.ndarray:
        """True base linear velocity (m/s, world ENU)."""
        start = self.index.root_qvel.start
        return self.data.qvel[start:start + 3].copy()

    @property
    def rates_flu(self) -> np.ndarray:
        """True base angular velocity (rad/s, body FLU)."""
        start = self.index.root_qvel.start
        return self.data.qvel[start + 3:start + 6].copy()

    @property
    def tilt_rad(self) -> float:
        """True tilt of the left arm (rad)."""
        return float(self.data.qpos[self.index.tilt_qpos[0]])

    @property
    def motor_state(self) -> np.ndarray:
        """Lagged normalised commands inside the motor models (PX4 order)."""
        return self.data.act[self._motor_act]

    @property
    def rotor_thrust_n(self) -> np.ndarray:
        """Actual thrust of each rotor (N): gain (with faults) x lagged command."""
        return self.model.actuator_gainprm[self._motors, 0] * self.motor_state

    def esc_rpm(self) -> np.ndarray:
        """ESC telemetry RPM: max_rpm x sqrt(thrust / c_T) per rotor (PX4 order)."""
        ratio = np.maximum(self.rotor_thrust_n, 0.0) * self._inverse_thrust_coefficient
        return self.vehicle.rotors.max_rpm * np.sqrt(ratio)

    def wheel_contact(self) -> bool:
        """True when any wheel touches the ground."""
        found = self.data.sensordata
        return any(found[a + _CONTACT_FOUND] > 0.0 for a in self.index.wheel_contact)

    def base_contact(self) -> bool:
        """True when the base box touches the ground."""
        return bool(self.data.sensordata[self.index.base_contact + _CONTACT_FOUND] > 0.0)

    def on_ground(self) -> bool:
        """A wheel or the base rests on the ground."""
        return self.wheel_contact() or self.base_contact()

    def interpolated_imu(self, fraction: float) -> tuple[np.ndarray, np.ndarray]:
        """True gyro (rad/s) and specific force (m/s^2), body FLU, at ``fraction`` in [0, 1]
        between the previous and the latest sensor evaluation."""
        before, now = self.sensors_before, self.sensors_now
        index = self.index
        gyro = before[index.gyro] + (now[index.gyro] - before[index.gyro]) * fraction
        accel = before[index.accelerometer] + (
            now[index.accelerometer] - before[index.accelerometer]) * fraction
        return gyro, accel

    def encoder_truth(self) -> float:
        """Tilt encoder reading before noise (rad)."""
        return float(self.sensors_now[self.index.tilt_encoder][0])

