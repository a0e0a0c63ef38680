"""Fly one episode of any :class:`~atmo_deploy.control.Controller` in the MuJoCo model.

:func:`fly_episode` builds the model from the vehicle (optionally with degraded rotors or
another motor time constant), places the robot, and then, every control period: records the
true state, hands the controller the state delayed by the observation delay (as a
:class:`~atmo_deploy.control.VehicleState` in ENU/FLU, optionally with uniform noise), writes its
:class:`Command` to ``ctrl``
and steps the physics for one control period. Landing metrics come from the one shared
definition, :class:`atmo_deploy.landing.TouchdownTracker`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np

from atmo_deploy.control import Command, Controller, VehicleState
from atmo_deploy.frames import euler_zyx_to_quat, quat_multiply
from atmo_deploy.landing import LandingOutcome, TouchdownTracker
from atmo_deploy.vehicle import (
    ModelIndex,
    Vehicle,
    load_model,
    set_base_pose,
    set_motor_state,
    set_tilt,
    static_hover_trim,
)


@dataclass(frozen=True)
class InitialState:
    """Where an episode starts (world ENU, body FLU).

    Attributes:
        position_enu: base COM position (m).
        quat_enu_flu: attitude (w, x, y, z), FLU body -> ENU world.
        velocity_enu: base linear velocity (m/s, world).
        rates_flu: body angular velocity (rad/s, body FLU).
        tilt_rad: arm tilt (rad).
        motor_command: settled motor filter state (normalised, PX4 order); None = the static
            hover trim at ``tilt_rad`` (the robot was hovering under another controller).
        goal_enu: landing goal (m, world ENU, z = 0 on the ground).
    """

    position_enu: tuple[float, float, float] = (0.0, 0.0, 1.25)
    quat_enu_flu: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    velocity_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_flu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_rad: float = 0.0
    motor_command: tuple[float, float, float, float] | None = None
    goal_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Push:
    """A constant force on the base, fixed in the body, for a while.

    Attributes:
        force_flu: force (N, body FLU), applied at the base COM.
        start_s: start time (s).
        duration_s: duration (s).
    """

    force_flu: tuple[float, float, float]
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class ObservationNoise:
    """Uniform noise, ``U(-1, 1) x scale`` per component, on the state handed to the controller.

    The defaults are the training's observation noise (atmo-robot.md section 6.2). Attitude
    noise is a rotation by a small angle about each body axis (the training perturbs the nine
    rotation-matrix elements by the same 0.005).

    Attributes:
        position_m: base position (m).
        attitude_rad: attitude, per body axis (rad).
        velocity_m_s: linear velocity (m/s).
        rates_rad_s: body rates (rad/s).
        tilt_rad: tilt (rad).
    """

    position_m: float = 0.005
    attitude_rad: float = 0.005
    velocity_m_s: float = 0.035
    rates_rad_s: float = 0.035
    tilt_rad: float = 0.018


@dataclass(frozen=True)
class EpisodeResult:
    """Trajectory (one row per control tick, true state before the command) and outcome.

    Attributes:
        time_s: sample times (T,) (s).
        position_enu: base COM position (T, 3) (m).
        quat_enu_flu: attitude (T, 4) (w, x, y, z).
        velocity_enu: base linear velocity (T, 3) (m/s).
        rates_flu: body rates (T, 3) (rad/s).
        tilt_rad: tilt (T,) (rad).
        motors: commanded motors (T, 4) (normalised).
        tilt_rate: commanded tilt rate (T,) (fraction of the rate limit).
        wheel_contact: any wheel touches the ground (T,).
        base_contact: the base box touches the ground (T,).
        act_ms: wall time of each ``controller.act`` call (T,) (ms).
        outcome: landing metrics (arrays of shape (1,)).
    """

    time_s: np.ndarray
    position_enu: np.ndarray
    quat_enu_flu: np.ndarray
    velocity_enu: np.ndarray
    rates_flu: np.ndarray
    tilt_rad: np.ndarray
    motors: np.ndarray
    tilt_rate: np.ndarray
    wheel_contact: np.ndarray
    base_contact: np.ndarray
    act_ms: np.ndarray
    outcome: LandingOutcome = field(repr=False)


def _episode_vehicle(vehicle: Vehicle, rotor_efficiency: tuple[float, ...] | None,
                     motor_time_constant: float | None) -> Vehicle:
    rotors: dict[str, object] = {}
    if rotor_efficiency is not None:
        rotors["efficiency"] = list(rotor_efficiency)
    if motor_time_constant is not None:
        rotors["time_constant"] = motor_time_constant
    return vehicle.replace(rotors=rotors) if rotors else vehicle


def _sample(data: mujoco.MjData, index: ModelIndex) -> np.ndarray:
    """Raw state row: time, qpos root (7), qvel root (6), tilt."""
    return np.concatenate([[data.time], data.qpos[index.root_qpos], data.qvel[index.root_qvel],
                           [data.qpos[index.tilt_qpos[0]]]])


def _vehicle_state(row: np.ndarray, goal_enu: np.ndarray, noise: ObservationNoise | None,
                   rng: np.random.Generator) -> VehicleState:
    position, quat, velocity = row[1:4].copy(), row[4:8].copy(), row[8:11].copy()
    rates, tilt = row[11:14].copy(), float(row[14])
    if noise is not None:
        draw = rng.uniform(-1.0, 1.0, 13)
        position += draw[0:3] * noise.position_m
        quat = quat_multiply(quat, euler_zyx_to_quat(*(draw[3:6] * noise.attitude_rad)))
        velocity += draw[6:9] * noise.velocity_m_s
        rates += draw[9:12] * noise.rates_rad_s
        tilt += draw[12] * noise.tilt_rad
    return VehicleState(time_s=float(row[0]), position_enu=position, quat_enu_flu=quat,
                        velocity_enu=velocity, rates_flu=rates, tilt_rad=tilt,
                        goal_enu=goal_enu.copy())


def fly_episode(controller: Controller, vehicle: Vehicle, *,
                initial_state: InitialState | None = None, duration_s: float = 5.0,
                observation_delay_s: float = 0.02, push: Push | None = None,
                rotor_efficiency: tuple[float, ...] | None = None,
                motor_time_constant: float | None = None,
                observation_noise: ObservationNoise | None = None, seed: int = 0
                ) -> EpisodeResult:
    """Fly ``controller`` for one episode in MuJoCo.

    Args:
        controller: any controller; it is reset first. Its ``control_period`` must be a whole
            number of physics steps.
        vehicle: the simulated vehicle (the controller may hold another, nominal one).
        initial_state: start; None = hovering 1.25 m above the goal at tilt 0.
        duration_s: episode length (s).
        observation_delay_s: age of the state handed to the controller (s), rounded to whole
            physics steps.
        push: optional body-fixed force on the base.
        rotor_efficiency: per-rotor thrust and moment scale (PX4 order) of the simulated rotors.
        motor_time_constant: simulated motor time constant T_m (s); None = the vehicle's.
        observation_noise: noise on the state handed to the controller; None = exact.
        seed: seeds the observation noise (the physics is deterministic).

    Returns:
        The trajectory and the landing outcome. The episode is cut short (terminated) only when
        the physics state stops being finite.
    """
    rng = np.random.default_rng(seed)
    start = initial_state or InitialState()
    sim_vehicle = _episode_vehicle(vehicle, rotor_efficiency, motor_time_constant)
    model = load_model(sim_vehicle, spawn_height=start.position_enu[2])
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, start.tilt_rad)
    set_base_pose(data, index, np.asarray(start.position_enu), np.asarray(start.quat_enu_flu))
    data.qvel[index.root_qvel] = np.concatenate([start.velocity_enu, start.rates_flu])
    motors0 = (static_hover_trim(model, start.tilt_rad) if start.motor_command is None
               else np.asarray(start.motor_command))
    set_motor_state(data, index, motors0)
    data.ctrl[list(index.motor_actuators)] = motors0
    mujoco.mj_forward(model, data)

    timestep = model.opt.timestep
    substeps = round(controller.control_period / timestep)
    if substeps < 1 or abs(substeps * timestep - controller.control_period) > 1e-9:
        raise ValueError(f"control period {controller.control_period} s is not a whole number "
                         f"of {timestep} s physics steps")
    delay_steps = round(observation_delay_s / timestep)
    history: deque[np.ndarray] = deque([_sample(data, index)] * (delay_steps + 1),
                                       maxlen=delay_steps + 1)
    goal = np.asarray(start.goal_enu, dtype=float)
    ticks = round(duration_s / controller.control_period)
    rows = np.zeros((ticks, 15))
    commands = np.zeros((ticks, 5))
    contacts = np.zeros((ticks, 2), dtype=bool)
    act_ms = np.zeros(ticks)
    tracker = TouchdownTracker(1)
    motor_ids = list(index.motor_actuators)
    base_body = index.base_body
    controller.reset()
    terminated = False
    for tick in range(ticks):
        row = history[-1]
        wheel = any(data.sensordata[a] > 0.0 for a in index.wheel_contact)
        base = bool(data.sensordata[index.base_contact] > 0.0)
        rows[tick], contacts[tick] = row, (wheel, base)
        finite = bool(np.all(np.isfinite(row)))
        tracker.update(row[0], np.array([wheel]), np.array([base]), np.array([row[14]]),
                       np.array([row[10]]), np.array([np.linalg.norm(row[1:3] - goal[:2])]),
                       np.array([not finite]))
        if not finite:
            terminated = True
            break
        began = time.perf_counter()
        command: Command = controller.act(_vehicle_state(history[0], goal, observation_noise,
                                                         rng))
        act_ms[tick] = (time.perf_counter() - began) * 1e3
        motors = np.clip(np.nan_to_num(np.asarray(command.motors, dtype=float)), 0.0, 1.0)
        tilt_rate = float(np.clip(np.nan_to_num(command.tilt_rate), -1.0, 1.0))
        commands[tick] = (*motors, tilt_rate)
        data.ctrl[motor_ids] = motors
        data.ctrl[index.tilt_actuator] = tilt_rate
        for _ in range(substeps):
            if push is not None and push.start_s <= data.time < push.start_s + push.duration_s:
                rotation = data.xmat[base_body].reshape(3, 3)
                data.xfrc_applied[base_body, :3] = rotation @ np.asarray(push.force_flu)
            else:
                data.xfrc_applied[base_body, :3] = 0.0
            mujoco.mj_step(model, data)
            history.append(_sample(data, index))
    count = tick + 1 if terminated else ticks
    return EpisodeResult(
        time_s=rows[:count, 0], position_enu=rows[:count, 1:4], quat_enu_flu=rows[:count, 4:8],
        velocity_enu=rows[:count, 8:11], rates_flu=rows[:count, 11:14], tilt_rad=rows[:count, 14],
        motors=commands[:count, :4], tilt_rate=commands[:count, 4],
        wheel_contact=contacts[:count, 0], base_contact=contacts[:count, 1],
        act_ms=act_ms[:count], outcome=tracker.outcome(),
    )
