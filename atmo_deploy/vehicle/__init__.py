"""The one physical model of ATMO: parameters (``vehicle.yaml``) and the generated MuJoCo model."""

from atmo_deploy.vehicle.mjcf import (
    MOTOR_LAYOUT,
    MOTOR_NAMES,
    TiltActuatorParameters,
    build_mjcf,
    tilt_actuator_parameters,
)
from atmo_deploy.vehicle.model import (
    ModelIndex,
    allocation_matrix,
    composite_com,
    composite_inertia,
    load_model,
    rotor_axes,
    set_base_pose,
    set_motor_state,
    set_tilt,
    static_hover_trim,
    tilt_rate_limit,
)
from atmo_deploy.vehicle.params import (
    NUM_ROTORS,
    SCHEMA,
    Vehicle,
    VehicleError,
    default_vehicle,
    load_vehicle,
    save_vehicle,
    vehicle_from_dict,
)

__all__ = [
    "MOTOR_LAYOUT",
    "MOTOR_NAMES",
    "NUM_ROTORS",
    "SCHEMA",
    "ModelIndex",
    "TiltActuatorParameters",
    "Vehicle",
    "VehicleError",
    "allocation_matrix",
    "build_mjcf",
    "composite_com",
    "composite_inertia",
    "default_vehicle",
    "load_model",
    "load_vehicle",
    "rotor_axes",
    "save_vehicle",
    "set_base_pose",
    "set_motor_state",
    "set_tilt",
    "static_hover_trim",
    "tilt_actuator_parameters",
    "tilt_rate_limit",
    "vehicle_from_dict",
]
