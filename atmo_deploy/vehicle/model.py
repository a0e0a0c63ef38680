"""Load the generated MuJoCo model and address its parts by name.

Everything downstream (training, emulator, benchmark) gets its ``MjModel`` from
:func:`load_model` and its indices from :class:`ModelIndex`, so nobody hard-codes an address.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from atmo_deploy.vehicle.mjcf import (
    ACCEL_SENSOR,
    ARM_JOINT,
    BASE_BODY,
    BASE_CONTACT_SENSOR,
    COM_VELOCITY_SENSOR,
    GYRO_SENSOR,
    MOTOR_NAMES,
    ROTOR_SITES,
    TILT_ACTUATOR,
    TILT_SENSOR,
    WHEEL_CONTACT_SENSORS,
    build_mjcf,
)
from atmo_deploy.vehicle.params import NUM_ROTORS, Vehicle


def load_model(vehicle: Vehicle, spawn_height: float = 1.0) -> mujoco.MjModel:
    """Compile the MuJoCo model of ``vehicle`` (base ``spawn_height`` m above the ground)."""
    return mujoco.MjModel.from_xml_string(build_mjcf(vehicle, spawn_height))


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, kind, name)
    if index < 0:
        raise KeyError(f"model has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return index


@dataclass(frozen=True)
class ModelIndex:
    """Addresses into ``MjModel``/``MjData`` arrays for the parts of ATMO.

    Attributes:
        base_body: body id of ``base_link``.
        root_qpos: slice of qpos holding the base position (m, ENU) and quaternion (w, x, y, z).
        root_qvel: slice of qvel holding linear velocity (m/s, world ENU) and angular velocity
            (rad/s, body FLU) of the base.
        tilt_qpos: qpos addresses of the left and right tilt hinges (rad).
        tilt_dof: qvel addresses of the two hinges.
        motor_actuators: actuator ids of motors 1..4 (PX4 order).
        motor_act: act addresses of the motor filters (normalised command).
        tilt_actuator: actuator id of ``tilt``.
        tilt_act: act address of the tilt integrator (s at full rate).
        rotor_sites: site ids of ``rotor1``..``rotor4``.
        gyro, accelerometer, tilt_encoder: sensordata slices.
        com_velocity: sensordata slice of the whole robot's COM velocity (m/s, world ENU).
        wheel_contact: sensordata addresses of each wheel's (found, force xyz) block.
        base_contact: sensordata address of the base box's (found, force xyz) block.
    """

    base_body: int
    root_qpos: slice
    root_qvel: slice
    tilt_qpos: tuple[int, int]
    tilt_dof: tuple[int, int]
    motor_actuators: tuple[int, ...]
    motor_act: tuple[int, ...]
    tilt_actuator: int
    tilt_act: int
    rotor_sites: tuple[int, ...]
    gyro: slice
    accelerometer: slice
    tilt_encoder: slice
    com_velocity: slice
    wheel_contact: tuple[int, ...]
    base_contact: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIndex:
        """Look up every address by name in ``model``."""
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
        root_joint = model.body_jntadr[body]
        qpos0 = model.jnt_qposadr[root_joint]
        dof0 = model.jnt_dofadr[root_joint]
        hinges = [_id(model, mujoco.mjtObj.mjOBJ_JOINT, ARM_JOINT[arm]) for arm in ("arml", "armr")]
        motors = tuple(_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in MOTOR_NAMES)
        tilt = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, TILT_ACTUATOR)

        def sensor(name: str) -> slice:
            sid = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            start = int(model.sensor_adr[sid])
            return slice(start, start + int(model.sensor_dim[sid]))

        return cls(
            base_body=body,
            root_qpos=slice(int(qpos0), int(qpos0) + 7),
            root_qvel=slice(int(dof0), int(dof0) + 6),
            tilt_qpos=tuple(int(model.jnt_qposadr[j]) for j in hinges),
            tilt_dof=tuple(int(model.jnt_dofadr[j]) for j in hinges),
            motor_actuators=motors,
            motor_act=tuple(int(model.actuator_actadr[a]) for a in motors),
            tilt_actuator=tilt,
            tilt_act=int(model.actuator_actadr[tilt]),
            rotor_sites=tuple(_id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in ROTOR_SITES),
            gyro=sensor(GYRO_SENSOR),
            accelerometer=sensor(ACCEL_SENSOR),
            tilt_encoder=sensor(TILT_SENSOR),
            com_velocity=sensor(COM_VELOCITY_SENSOR),
            wheel_contact=tuple(sensor(n).start for n in WHEEL_CONTACT_SENSORS),
            base_contact=sensor(BASE_CONTACT_SENSOR).start,
        )


def tilt_rate_limit(model: mujoco.MjModel, index: ModelIndex) -> float:
    """The tilt rate limit (rad/s) compiled into ``model``: servo gain / stiffness."""
    stiffness = -model.actuator_biasprm[index.tilt_actuator, 1]
    return float(model.actuator_gainprm[index.tilt_actuator, 0] / stiffness)


def set_tilt(model: mujoco.MjModel, data: mujoco.MjData, index: ModelIndex,
             tilt_rad: float) -> None:
    """Put both arms and the tilt servo's target at ``tilt_rad`` (rad), at rest."""
    for adr in index.tilt_qpos:
        data.qpos[adr] = tilt_rad
    for adr in index.tilt_dof:
        data.qvel[adr] = 0.0
    data.act[index.tilt_act] = tilt_rad / tilt_rate_limit(model, index)


def set_motor_state(data: mujoco.MjData, index: ModelIndex, commands: np.ndarray) -> None:
    """Set the motor filters' state (normalised, PX4 order) as if settled at ``commands``."""
    for adr, value in zip(index.motor_act, np.broadcast_to(commands, (NUM_ROTORS,)), strict=True):
        data.act[adr] = value


def set_base_pose(data: mujoco.MjData, index: ModelIndex, position_enu: np.ndarray,
                  quat_enu_flu: np.ndarray | None = None) -> None:
    """Place the base COM at ``position_enu`` (m) with attitude ``quat_enu_flu`` (w, x, y, z)."""
    data.qpos[index.root_qpos.start:index.root_qpos.start + 3] = position_enu
    quat = np.array([1.0, 0.0, 0.0, 0.0]) if quat_enu_flu is None else quat_enu_flu
    data.qpos[index.root_qpos.start + 3:index.root_qpos.stop] = quat


def composite_com(model: mujoco.MjModel, data: mujoco.MjData, index: ModelIndex) -> np.ndarray:
    """Centre of mass of the whole robot (m, world ENU); needs ``mj_forward`` first."""
    return np.array(data.subtree_com[index.base_body])


def rotor_axes(data: mujoco.MjData, index: ModelIndex) -> tuple[np.ndarray, np.ndarray]:
    """Rotor centres (4x3, m, world) and thrust directions (4x3, unit, world)."""
    positions = np.array([data.site_xpos[s] for s in index.rotor_sites])
    axes = np.array([data.site_xmat[s].reshape(3, 3)[:, 2] for s in index.rotor_sites])
    return positions, axes


def allocation_matrix(model: mujoco.MjModel, tilt_rad: float = 0.0) -> np.ndarray:
    """4x4 map from normalised motor commands (PX4 order) to body wrench at ``tilt_rad``.

    Rows: force along body z (N) and moments about the composite COM (N m, body FLU), with the
    base level; columns: motors 1..4. Built from the model's rotor sites and actuator gains, so
    it includes efficiencies and the reaction torques.
    """
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, tilt_rad)
    mujoco.mj_forward(model, data)
    com = composite_com(model, data, index)
    positions, axes = rotor_axes(data, index)
    gain = model.actuator_gainprm[list(index.motor_actuators), 0]
    yaw_gear = model.actuator_gear[list(index.motor_actuators), 5]
    columns = []
    for i in range(NUM_ROTORS):
        force = axes[i] * gain[i]
        moment = np.cross(positions[i] - com, force) + axes[i] * gain[i] * yaw_gear[i]
        columns.append(np.concatenate([[force[2]], moment]))
    return np.array(columns).T


def static_hover_trim(model: mujoco.MjModel, tilt_rad: float = 0.0) -> np.ndarray:
    """Normalised motor commands (PX4 order) that balance weight and all three moments.

    Solves force_z = m g and zero roll, pitch and yaw moment about the composite COM with the
    base level at ``tilt_rad``. Raises ValueError when the trim leaves [0, 1].
    """
    weight = float(np.sum(model.body_mass)) * -model.opt.gravity[2]
    trim = np.linalg.solve(allocation_matrix(model, tilt_rad), np.array([weight, 0.0, 0.0, 0.0]))
    if np.any(trim < 0.0) or np.any(trim > 1.0):
        raise ValueError(f"no hover trim within [0, 1] at tilt {tilt_rad:.3f} rad: {trim}")
    return trim


def composite_inertia(model: mujoco.MjModel, tilt_rad: float = 0.0) -> np.ndarray:
    """Inertia tensor (3x3, kg m^2, FLU axes) of the whole robot about its COM at ``tilt_rad``."""
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, tilt_rad)
    mujoco.mj_forward(model, data)
    com = composite_com(model, data, index)
    total = np.zeros((3, 3))
    for body in range(1, model.nbody):
        rotation = data.ximat[body].reshape(3, 3)
        inertia_local = rotation @ np.diag(model.body_inertia[body]) @ rotation.T
        offset = data.xipos[body] - com
        mass = model.body_mass[body]
        total += inertia_local + mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))
    return total
