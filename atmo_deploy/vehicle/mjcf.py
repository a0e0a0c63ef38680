"""Generate ATMO's MJCF from a :class:`~atmo_deploy.vehicle.params.Vehicle`.

The XML is generated, never hand-kept, so it cannot drift from ``vehicle.yaml``. The written
file loads in plain MuJoCo and flies by setting ``ctrl`` alone:

- ``ctrl[0:4]`` (actuators ``motor1``..``motor4``, PX4 order FR, RL, FL, RR): normalised thrust
  command in [0, 1]; thrust = c_T x (exact first-order filter of the command, time constant T_m)
  along the rotor axis, reaction torque c_M x thrust about it with PX4 spin directions.
- ``ctrl[4]`` (actuator ``tilt``): commanded tilt rate as a fraction of the rate limit, in
  [-1, 1]; integrated into the target of a stiff position servo that drives both arms through a
  tendon; an equality constraint keeps the arms equal; the target is limited to the tilt range.

World frame ENU (z up), body frame FLU; see :mod:`atmo_deploy.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from atmo_deploy.frames import frd_to_flu, inertia_frd_to_flu
from atmo_deploy.vehicle.params import NUM_ROTORS, Vehicle

# PX4 quad-X motor layout: (arm, front(+1)/rear(-1), spin (+1 = CCW seen from above)).
MOTOR_LAYOUT: tuple[tuple[str, int, int], ...] = (
    ("armr", +1, +1),  # motor 1, front-right, CCW
    ("arml", -1, +1),  # motor 2, rear-left, CCW
    ("arml", +1, -1),  # motor 3, front-left, CW
    ("armr", -1, -1),  # motor 4, rear-right, CW
)
ARM_SIDE_FRD = {"armr": +1.0, "arml": -1.0}  # sign of body y (FRD) of each arm
ARM_JOINT = {"armr": "base_to_armr", "arml": "base_to_arml"}
ARM_HINGE_AXIS_FLU = {"armr": (1.0, 0.0, 0.0), "arml": (-1.0, 0.0, 0.0)}

MOTOR_NAMES = tuple(f"motor{i + 1}" for i in range(NUM_ROTORS))
ROTOR_SITES = tuple(f"rotor{i + 1}" for i in range(NUM_ROTORS))
WHEEL_GEOMS = tuple(f"wheel{i + 1}" for i in range(NUM_ROTORS))
WHEEL_CONTACT_SENSORS = tuple(f"wheel{i + 1}_contact" for i in range(NUM_ROTORS))
BASE_CONTACT_SENSOR = "base_contact"
COM_VELOCITY_SENSOR = "com_velocity"
BASE_GEOM = "base_collision"
TILT_ACTUATOR = "tilt"
TILT_SENSOR = "tilt_encoder"
GYRO_SENSOR = "imu_gyro"
ACCEL_SENSOR = "imu_accel"
BASE_BODY = "base_link"
GROUND_GEOM = "ground"


@dataclass(frozen=True)
class TiltActuatorParameters:
    """Parameters of the ``tilt`` actuator for a given rate limit.

    The actuator's activation integrates ``ctrl`` (fraction of the rate limit) over time, so it
    is in seconds-at-full-rate; the servo target angle is ``rate_limit x act`` (rad).
    """

    gain: float  # N m per unit act (= stiffness x rate_limit)
    bias: tuple[float, float, float]  # affine bias (0, -stiffness, -damping)
    act_range: tuple[float, float]  # limits of act (s), i.e. tilt range / rate limit


def tilt_actuator_parameters(vehicle: Vehicle, rate_limit: float | None = None
                             ) -> TiltActuatorParameters:
    """The tilt servo's gain, bias and activation range (rate limit in rad/s; default vehicle's).

    Training uses this to randomise the tilt rate per environment without rebuilding the model.
    """
    tilt = vehicle.tilt
    rate = tilt.rate_limit if rate_limit is None else rate_limit
    return TiltActuatorParameters(
        gain=tilt.servo_stiffness * rate,
        bias=(0.0, -tilt.servo_stiffness, -tilt.servo_damping),
        act_range=(tilt.min_angle / rate, tilt.max_angle / rate),
    )


def _vec(values: np.ndarray | tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def rotor_offset_flu(vehicle: Vehicle, motor_index: int) -> np.ndarray:
    """Rotor centre relative to its arm's pivot at tilt 0 (m, FLU), motor_index 0..3 PX4 order."""
    arm, front, _ = MOTOR_LAYOUT[motor_index]
    x, y, z = vehicle.geometry.rotor_offset
    return frd_to_flu([front * x, ARM_SIDE_FRD[arm] * y, z])


def pivot_offset_flu(vehicle: Vehicle, arm: str) -> np.ndarray:
    """Tilt pivot of ``arm`` relative to the base COM (m, FLU)."""
    x, y, z = vehicle.geometry.pivot_offset
    return frd_to_flu([x, ARM_SIDE_FRD[arm] * y, z])


def _arm_inertial(vehicle: Vehicle, arm: str) -> tuple[np.ndarray, np.ndarray]:
    side = ARM_SIDE_FRD[arm]
    x, y, z = vehicle.geometry.arm_com_offset
    com = frd_to_flu([x, side * y, z])
    ixx, iyy, izz, ixy, ixz, iyz = vehicle.mass.arm_inertia
    mirrored = (ixx, iyy, izz, side * ixy, ixz, side * iyz)  # mirroring y flips ixy and iyz
    return com, inertia_frd_to_flu(mirrored)


def _arm_xml(vehicle: Vehicle, arm: str) -> str:
    tilt = vehicle.tilt
    com, inertia = _arm_inertial(vehicle, arm)
    wheel = vehicle.geometry
    lines = [
        f'      <body name="{arm}" pos="{_vec(pivot_offset_flu(vehicle, arm))}">',
        f'        <joint name="{ARM_JOINT[arm]}" type="hinge" '
        f'axis="{_vec(ARM_HINGE_AXIS_FLU[arm])}" range="{tilt.min_angle:.9g} {tilt.max_angle:.9g}" '
        'armature="0.001" damping="0.01" solreflimit="0.01 1"/>',
        f'        <inertial pos="{_vec(com)}" mass="{vehicle.mass.arm_mass:.9g}" '
        f'fullinertia="{_vec(inertia)}"/>',
        f'        <geom name="{arm}_link" type="capsule" fromto="0 0 0 {_vec(com * 2.0)}" '
        'size="0.012" contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.35 1"/>',
    ]
    for index, (motor_arm, _, spin) in enumerate(MOTOR_LAYOUT):
        if motor_arm != arm:
            continue
        pos = _vec(rotor_offset_flu(vehicle, index))
        rgba = "0.85 0.3 0.2 1" if spin > 0 else "0.2 0.45 0.85 1"
        lines += [
            f'        <geom name="{WHEEL_GEOMS[index]}" type="cylinder" pos="{pos}" '
            f'size="{wheel.wheel_radius:.9g} {wheel.wheel_half_width:.9g}" '
            'contype="1" conaffinity="0" condim="3" rgba="0.1 0.1 0.1 0.6"/>',
            f'        <site name="{ROTOR_SITES[index]}" pos="{pos}" size="0.01" rgba="{rgba}"/>',
            f'        <body name="propeller{index + 1}" pos="{pos}">',
            f'          <inertial pos="0 0 0" mass="{vehicle.mass.rotor_mass:.9g}" '
            f'diaginertia="{_vec(vehicle.mass.rotor_inertia)}"/>',
            f'          <geom type="cylinder" size="0.11 0.003" contype="0" conaffinity="0" '
            f'group="2" rgba="{rgba}"/>',
            "        </body>",
        ]
    lines.append("      </body>")
    return "\n".join(lines)


def _base_xml(vehicle: Vehicle, spawn_height: float) -> str:
    geometry = vehicle.geometry
    half = np.asarray(geometry.base_half_extents)
    pivot_z = pivot_offset_flu(vehicle, "armr")[2]
    centre_z = pivot_z - geometry.base_bottom_below_pivot + half[2]
    inertia = inertia_frd_to_flu(vehicle.mass.base_inertia)
    return "\n".join([
        f'    <body name="{BASE_BODY}" pos="0 0 {spawn_height:.9g}">',
        '      <freejoint name="root"/>',
        f'      <inertial pos="0 0 0" mass="{vehicle.mass.base_mass:.9g}" '
        f'fullinertia="{_vec(inertia)}"/>',
        f'      <geom name="{BASE_GEOM}" type="box" pos="0 0 {centre_z:.9g}" '
        f'size="{_vec(half)}" contype="1" conaffinity="0" condim="3" rgba="0.55 0.55 0.6 1"/>',
        '      <site name="imu" pos="0 0 0" size="0.01"/>',
        _arm_xml(vehicle, "armr"),
        _arm_xml(vehicle, "arml"),
        "    </body>",
    ])


def _actuators_xml(vehicle: Vehicle) -> str:
    rotors = vehicle.rotors
    thrust = vehicle.effective_thrust_coefficient
    lines = ["  <actuator>"]
    for index, (_, _, spin) in enumerate(MOTOR_LAYOUT):
        torque = -spin * rotors.moment_coefficient[index]
        lines.append(
            f'    <general name="{MOTOR_NAMES[index]}" site="{ROTOR_SITES[index]}" '
            f'gear="0 0 1 0 0 {torque:.9g}" ctrlrange="0 1" dyntype="filterexact" '
            f'dynprm="{rotors.time_constant:.9g}" gainprm="{thrust[index]:.9g}" '
            'biastype="none" actearly="true"/>'
        )
    params = tilt_actuator_parameters(vehicle)
    lines += [
        f'    <general name="{TILT_ACTUATOR}" tendon="tilt" ctrlrange="-1 1" dyntype="integrator" '
        f'actlimited="true" actrange="{_vec(params.act_range)}" gaintype="fixed" '
        f'gainprm="{params.gain:.9g}" biastype="affine" biasprm="{_vec(params.bias)}"/>',
        "  </actuator>",
    ]
    return "\n".join(lines)


def _sensors_xml() -> str:
    lines = [
        "  <sensor>",
        f'    <gyro name="{GYRO_SENSOR}" site="imu"/>',
        f'    <accelerometer name="{ACCEL_SENSOR}" site="imu"/>',
        f'    <jointpos name="{TILT_SENSOR}" joint="base_to_arml"/>',
        f'    <subtreelinvel name="{COM_VELOCITY_SENSOR}" body="{BASE_BODY}"/>',
    ]
    lines += [
        f'    <contact name="{WHEEL_CONTACT_SENSORS[i]}" geom1="{WHEEL_GEOMS[i]}" '
        f'geom2="{GROUND_GEOM}" data="found force" reduce="netforce" num="1"/>'
        for i in range(NUM_ROTORS)
    ]
    lines += [
        f'    <contact name="{BASE_CONTACT_SENSOR}" geom1="{BASE_GEOM}" geom2="{GROUND_GEOM}" '
        'data="found force" reduce="netforce" num="1"/>',
        "  </sensor>",
    ]
    return "\n".join(lines)


def build_mjcf(vehicle: Vehicle, spawn_height: float = 1.0) -> str:
    """MJCF text of ``vehicle`` with the base spawned ``spawn_height`` m above the ground."""
    sim = vehicle.simulation
    friction = sim.ground_friction
    return "\n".join([
        f"<mujoco model={quoteattr(vehicle.name)}>",
        "  <!-- Generated by atmo_deploy.vehicle.mjcf from vehicle parameters; do not edit. -->",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{sim.timestep:.9g}" integrator="implicitfast" '
        f'gravity="0 0 {-sim.gravity:.9g}"/>',
        '  <visual><global offwidth="1280" offheight="720"/></visual>',
        "  <worldbody>",
        '    <light pos="0 0 4" dir="0 0 -1" directional="true"/>',
        f'    <geom name="{GROUND_GEOM}" type="plane" size="0 0 1" '
        f'friction="{friction:.9g} 0.005 0.0001" contype="0" conaffinity="1" '
        'rgba="0.8 0.85 0.8 1"/>',
        _base_xml(vehicle, spawn_height),
        "  </worldbody>",
        "  <tendon>",
        '    <fixed name="tilt">',
        '      <joint joint="base_to_arml" coef="0.5"/>',
        '      <joint joint="base_to_armr" coef="0.5"/>',
        "    </fixed>",
        "  </tendon>",
        "  <equality>",
        '    <joint name="arms_equal" joint1="base_to_armr" joint2="base_to_arml" '
        'polycoef="0 1 0 0 0"/>',
        "  </equality>",
        _actuators_xml(vehicle),
        _sensors_xml(),
        "</mujoco>",
        "",
    ])
