"""Standard topic names of ATMO flight logs and the message type each one carries."""

from __future__ import annotations

import re
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Topics:
    """Topic names used by the runtime, the emulator and ``atmo-sysid``.

    PX4 topics keep PX4's frames (NED world, FRD body) and PX4 timestamps (µs of vehicle time).
    Attribute access (``TOPICS.esc_status``) and item access (``TOPICS["esc_status"]``) both work.
    """

    vehicle_odometry: str = "/fmu/out/vehicle_odometry"
    """State estimate (px4_msgs/msg/VehicleOdometry, NED/FRD)."""
    actuator_motors_in: str = "/fmu/in/actuator_motors"
    """Motor commands sent by the companion (px4_msgs/msg/ActuatorMotors)."""
    actuator_motors_out: str = "/fmu/out/actuator_motors"
    """Motor commands as applied by the vehicle (px4_msgs/msg/ActuatorMotors)."""
    esc_status: str = "/fmu/out/esc_status"
    """ESC telemetry, RPM per motor (px4_msgs/msg/EscStatus)."""
    sensor_combined: str = "/fmu/out/sensor_combined"
    """IMU: gyro (rad/s) and specific force (m/s^2), FRD (px4_msgs/msg/SensorCombined)."""
    vehicle_angular_velocity: str = "/fmu/out/vehicle_angular_velocity"
    """Body rates, FRD (px4_msgs/msg/VehicleAngularVelocity)."""
    actuator_servos: str = "/fmu/out/actuator_servos"
    """Servo outputs (px4_msgs/msg/ActuatorServos)."""
    tilt_angle: str = "/atmo/tilt_angle"
    """Measured arm tilt in rad (atmo_msgs/msg/TiltAngle)."""
    tilt_command: str = "/atmo/tilt_command"
    """Tilt rate command, fraction of the rate limit (atmo_msgs/msg/TiltCommand)."""
    policy: str = "/atmo/policy"
    """Policy observation and action per step (atmo_msgs/msg/PolicyStep)."""
    loop_timing: str = "/atmo/loop_timing"
    """Control-loop timing (atmo_msgs/msg/LoopTiming)."""
    events: str = "/atmo/events"
    """Discrete events (atmo_msgs/msg/FlightEvent)."""
    truth_vehicle_odometry: str = "/atmo/truth/vehicle_odometry"
    """Emulator ground truth, same frames as vehicle_odometry (px4_msgs/msg/VehicleOdometry)."""

    def __getitem__(self, key: str) -> str:
        return getattr(self, key)

    def names(self) -> list[str]:
        """All topic names."""
        return [getattr(self, f.name) for f in fields(self)]


TOPICS = Topics()

#: Message type of each standard topic (used when a file's channel carries no schema).
TOPIC_TYPES: dict[str, str] = {
    TOPICS.vehicle_odometry: "px4_msgs/msg/VehicleOdometry",
    TOPICS.actuator_motors_in: "px4_msgs/msg/ActuatorMotors",
    TOPICS.actuator_motors_out: "px4_msgs/msg/ActuatorMotors",
    TOPICS.esc_status: "px4_msgs/msg/EscStatus",
    TOPICS.sensor_combined: "px4_msgs/msg/SensorCombined",
    TOPICS.vehicle_angular_velocity: "px4_msgs/msg/VehicleAngularVelocity",
    TOPICS.actuator_servos: "px4_msgs/msg/ActuatorServos",
    TOPICS.tilt_angle: "atmo_msgs/msg/TiltAngle",
    TOPICS.tilt_command: "atmo_msgs/msg/TiltCommand",
    TOPICS.policy: "atmo_msgs/msg/PolicyStep",
    TOPICS.loop_timing: "atmo_msgs/msg/LoopTiming",
    TOPICS.events: "atmo_msgs/msg/FlightEvent",
    TOPICS.truth_vehicle_odometry: "px4_msgs/msg/VehicleOdometry",
}

_VERSION_SUFFIX = re.compile(r"_v\d+$")


def topic_pattern(topic_regex: str) -> re.Pattern[str]:
    """Compile a topic name or regex so that it also matches a ``_vN`` version suffix."""
    return re.compile(rf"^(?:{topic_regex})(?:_v\d+)?$")


def unversioned(topic: str) -> str:
    """Strip a PX4 ``_vN`` version suffix from a topic name."""
    return _VERSION_SUFFIX.sub("", topic)
