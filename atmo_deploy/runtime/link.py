"""The link between the companion computer and the flight controller.

:class:`VehicleLink` is the seam: the rest of the runtime only sees the typed events below
(in PX4's frames, NED world / FRD body, µs of vehicle time) and calls its send methods.
:class:`MavlinkLink` implements it over MAVLink 2 with pymavlink, as the emulator
(``atmo-hil serve``, docs/mavlink.md) speaks it. Real PX4 >= 1.14 ignores
SET_ACTUATOR_CONTROL_TARGET; a ROS 2 / uXRCE-DDS link (``/fmu/in/actuator_motors``) would be
another implementation of the same interface (docs/runtime.md).
"""

from __future__ import annotations

import os
import select
import struct
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from typing import Union

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from atmo_deploy.errors import AtmoError
from atmo_deploy.frames import quat_to_matrix

#: Our identity on the link: a companion computer (as MAVSDK uses system 245).
COMPANION_SYSTEM = 245
COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT = 1
TILT_RATE_CONTROL_INDEX = 4  # controls[4] of SET_ACTUATOR_CONTROL_TARGET group 0
TILT_DEBUG_NAME = "TILT"  # DEBUG_VECT carrying the tilt encoder (docs/mavlink.md §2.1)
#: ESC_STATUS (291) is not in pymavlink 2.4.50's dialects; it arrives as an unknown message.
ESC_STATUS_TYPE = "UNKNOWN_291"
_ESC_STATUS = struct.Struct("<Q4i4f4fB")  # time_usec, rpm[4], voltage[4], current[4], index
MAVLINK2_MAGIC = 0xFD
MAVLINK2_HEADER = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid[3]


class FlightMode(Enum):
    """PX4 modes as (main mode, sub mode) of the HEARTBEAT custom_mode (px4_custom_mode.h)."""

    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """The 32-bit custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """The mode of a HEARTBEAT custom_mode, or None for modes the runtime does not use."""
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for mode in cls:
            if mode.value == (main, sub) or (mode.value[1] == 0 and mode.value[0] == main):
                return mode
        return None


class LandedState(Enum):
    """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Odometry:
    """One state estimate, PX4 frames.

    Attributes:
        time_us: vehicle time of the estimate (µs).
        position_ned: base position (m, world NED).
        quat_ned_frd: attitude FRD body -> NED world (w, x, y, z).
        velocity_ned: linear velocity (m/s, world NED).
        rates_frd: angular velocity (rad/s, body FRD).
        received_s: wall time of reception (s, ``time.perf_counter``).
    """

    time_us: int
    position_ned: np.ndarray
    quat_ned_frd: np.ndarray
    velocity_ned: np.ndarray
    rates_frd: np.ndarray
    received_s: float


@dataclass(frozen=True)
class TiltFeedback:
    """Measured arm tilt: ``angle_rad`` (0 = quadrotor, pi/2 = drive) at ``time_us``."""

    time_us: int
    angle_rad: float
    received_s: float


@dataclass(frozen=True)
class Heartbeat:
    """The autopilot's HEARTBEAT: armed flag and PX4 custom mode."""

    armed: bool
    custom_mode: int
    received_s: float

    @property
    def mode(self) -> FlightMode | None:
        """The decoded flight mode (None when the runtime does not know it)."""
        return FlightMode.from_custom_mode(self.custom_mode)


@dataclass(frozen=True)
class Landed:
    """EXTENDED_SYS_STATE landed state."""

    state: LandedState
    received_s: float


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS: ``prearm_ok`` = the PREARM_CHECK health bit (the estimate is ready)."""

    prearm_ok: bool
    received_s: float


@dataclass(frozen=True)
class CommandAck:
    """COMMAND_ACK: ``command`` (MAV_CMD id) answered with ``result`` (MAV_RESULT)."""

    command: int
    result: int
    received_s: float

    @property
    def accepted(self) -> bool:
        """MAV_RESULT_ACCEPTED."""
        return self.result == mavutil.mavlink.MAV_RESULT_ACCEPTED


@dataclass(frozen=True)
class AppliedMotors:
    """Motor commands the vehicle applied (ACTUATOR_OUTPUT_STATUS), normalised, PX4 order."""

    time_us: int
    controls: np.ndarray
    received_s: float


@dataclass(frozen=True)
class EscRpm:
    """ESC telemetry: ``rpm`` per motor (PX4 order) at ``time_us`` (µs, vehicle time)."""

    time_us: int
    rpm: np.ndarray
    received_s: float


@dataclass(frozen=True)
class ParamValue:
    """PARAM_VALUE: a parameter's current value."""

    name: str
    value: float
    received_s: float


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT from the vehicle."""

    text: str
    severity: int
    received_s: float


@dataclass(frozen=True)
class RcChannels:
    """RC_CHANNELS: the pilot's transmitter, ``pwm_us[i]`` = channel i + 1 (µs, 0 = unused)."""

    pwm_us: tuple[int, ...]
    received_s: float


@dataclass(frozen=True)
class VehicleTime:
    """A bare vehicle-time stamp (µs) from a message that carries nothing else we use."""

    time_us: int
    received_s: float


LinkEvent = Union[Odometry, TiltFeedback, Heartbeat, Landed, SysStatus,  # noqa: UP007
                  CommandAck, AppliedMotors, EscRpm, ParamValue, StatusText, RcChannels,
                  VehicleTime]


class VehicleLink(ABC):
    """A connection to one flight controller.

    Implementations translate their wire into :data:`LinkEvent` objects and back. All methods
    are called from one thread.
    """

    @abstractmethod
    def poll(self, timeout_s: float) -> Iterator[LinkEvent]:
        """Wait up to ``timeout_s`` (wall s) for traffic, then yield the pending events in
        arrival order, decoding each only when asked for (so a consumer can act on an estimate
        before the rest of a burst is decoded)."""

    @abstractmethod
    def send_actuators(self, time_us: int, motors: np.ndarray, tilt_rate: float) -> None:
        """Send one direct actuator setpoint.

        Args:
            time_us: vehicle time of the state the command was computed from (µs).
            motors: normalised thrust commands in [0, 1], PX4 order (FR, RL, FL, RR).
            tilt_rate: tilt rate as a fraction of the rate limit in [-1, 1] (+ = to drive).
        """

    @abstractmethod
    def send_command(self, command: int, params: tuple[float, ...]) -> None:
        """Send a COMMAND_LONG-style command (MAV_CMD id, 7 params) to the autopilot."""

    @abstractmethod
    def set_param(self, name: str, value: float) -> None:
        """Set a float parameter (the vehicle answers with a :class:`ParamValue`)."""

    @abstractmethod
    def send_heartbeat(self) -> None:
        """Tell the vehicle that the companion is alive."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection (idempotent)."""

    def set_mode(self, mode: FlightMode) -> None:
        """Request a PX4 mode with MAV_CMD_DO_SET_MODE (acked as command 176)."""
        main, sub = mode.value
        flag = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.send_command(mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                          (float(flag), float(main), float(sub), 0.0, 0.0, 0.0, 0.0))

    def arm(self, armed: bool) -> None:
        """Arm or disarm with MAV_CMD_COMPONENT_ARM_DISARM (acked as command 400)."""
        self.send_command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                          (1.0 if armed else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def takeoff(self) -> None:
        """MAV_CMD_NAV_TAKEOFF with all params NaN (as MAVSDK): PX4 climbs to
        ``MIS_TAKEOFF_ALT`` above home (param 7 would be an AMSL altitude), then holds."""
        self.send_command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, (float("nan"),) * 7)


def _decode_esc_status(payload: bytes, received_s: float) -> EscRpm:
    """ESC_STATUS from its MAVLink 2 payload (trailing zeros truncated on the wire)."""
    time_us, *rest = _ESC_STATUS.unpack(payload[:_ESC_STATUS.size].ljust(_ESC_STATUS.size, b"\0"))
    return EscRpm(time_us=int(time_us), rpm=np.array(rest[:4], dtype=float),
                  received_s=received_s)


def mavlink_device(url: str) -> tuple[str, int]:
    """A MAVSDK-style URL as a pymavlink device string and baud rate.

    ``udpin://0.0.0.0:14540`` -> ``udpin:0.0.0.0:14540``; ``udpout://host:port``;
    ``tcp://host:port``; ``serial:///dev/ttyUSB0:921600``.
    """
    scheme, sep, rest = url.partition("://")
    if not sep or not rest:
        raise AtmoError(f"connection URL {url!r} is not scheme://address, for example "
                        "udpin://0.0.0.0:14540")
    if scheme in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit():
            raise AtmoError(f"connection URL {url!r} needs host:port")
        kind = "udpin" if scheme == "udp" else scheme
        return f"{kind}:{host}:{port}", 0
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise AtmoError(f"connection URL {url!r} needs serial:///dev/NAME:BAUD")
        return device, int(baud)
    raise AtmoError(f"connection URL scheme {scheme!r} is not one of udpin, udpout, tcp, serial")


class MavlinkLink(VehicleLink):
    """:class:`VehicleLink` over MAVLink 2 (pymavlink), talking to system ``target_system``.

    Args:
        url: MAVSDK-style connection URL (see :func:`mavlink_device`).
        target_system: the vehicle's MAVLink system id.
    """

    def __init__(self, url: str, target_system: int = 1) -> None:
        device, baud = mavlink_device(url)
        try:
            kwargs = {"baud": baud} if baud else {}
            self._conn = mavutil.mavlink_connection(
                device, source_system=COMPANION_SYSTEM, source_component=COMPANION_COMPONENT,
                autoreconnect=True, **kwargs)
        except OSError as error:
            raise AtmoError(f"cannot open {url}: {error.strerror or error}") from None
        self._target = target_system
        self._closed = False
        self.url = url

    def poll(self, timeout_s: float) -> Iterator[LinkEvent]:
        fd = self._fileno()
        if fd is not None and timeout_s > 0.0:
            select.select([fd], [], [], timeout_s)
        while True:
            try:
                msg = self._conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            event = self._decode(msg, time.perf_counter())
            if event is not None:
                yield event

    def send_actuators(self, time_us: int, motors: np.ndarray, tilt_rate: float) -> None:
        controls = [0.0] * 8
        controls[:4] = [float(m) for m in motors]
        controls[TILT_RATE_CONTROL_INDEX] = float(tilt_rate)
        self._conn.mav.set_actuator_control_target_send(
            int(time_us), 0, self._target, AUTOPILOT_COMPONENT, controls)

    def send_command(self, command: int, params: tuple[float, ...]) -> None:
        self._conn.mav.command_long_send(self._target, AUTOPILOT_COMPONENT, command, 0,
                                         *[float(p) for p in params])

    def set_param(self, name: str, value: float) -> None:
        self._conn.mav.param_set_send(self._target, AUTOPILOT_COMPONENT, name.encode(),
                                      float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)

    def send_heartbeat(self) -> None:
        self._conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                      mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                      mavutil.mavlink.MAV_STATE_ACTIVE)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._conn.close()

    def _fileno(self) -> int | None:
        port = getattr(self._conn, "port", None)
        try:
            return port.fileno() if port is not None else self._conn.fd
        except (AttributeError, OSError):
            return None

    def _decode(self, msg, received_s: float) -> LinkEvent | None:
        kind = msg.get_type()
        if kind == ESC_STATUS_TYPE:
            return self._decode_unknown_esc(bytes(msg.data), received_s)
        if msg.get_srcSystem() != self._target:
            return None
        if kind == "ODOMETRY":
            return Odometry(
                time_us=int(msg.time_usec),
                position_ned=np.array([msg.x, msg.y, msg.z], dtype=float),
                quat_ned_frd=np.array(msg.q, dtype=float),
                velocity_ned=self._velocity_ned(msg),
                rates_frd=np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float),
                received_s=received_s)
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                return None
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            return Heartbeat(armed=armed, custom_mode=int(msg.custom_mode), received_s=received_s)
        if kind == "SYS_STATUS":
            bit = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
            return SysStatus(prearm_ok=bool(msg.onboard_control_sensors_health & bit),
                             received_s=received_s)
        if kind == "EXTENDED_SYS_STATE":
            return Landed(state=LandedState(int(msg.landed_state)), received_s=received_s)
        if kind == "COMMAND_ACK":
            return CommandAck(command=int(msg.command), result=int(msg.result),
                              received_s=received_s)
        if kind == "ACTUATOR_OUTPUT_STATUS":
            return AppliedMotors(time_us=int(msg.time_usec),
                                 controls=np.array(msg.actuator[:4], dtype=float),
                                 received_s=received_s)
        if kind == "DEBUG_VECT":
            name = msg.name if isinstance(msg.name, str) else msg.name.decode()
            if name.rstrip("\x00") != TILT_DEBUG_NAME:
                return None
            return TiltFeedback(time_us=int(msg.time_usec), angle_rad=float(msg.x),
                                received_s=received_s)
        if kind == "RC_CHANNELS":
            count = int(msg.chancount)
            return RcChannels(pwm_us=tuple(int(getattr(msg, f"chan{i + 1}_raw"))
                                           for i in range(min(count, 18))),
                              received_s=received_s)
        if kind == "SYSTEM_TIME":
            return VehicleTime(time_us=int(msg.time_boot_ms) * 1000, received_s=received_s)
        if kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            return ParamValue(name=name.rstrip("\x00"), value=float(msg.param_value),
                              received_s=received_s)
        if kind == "STATUSTEXT":
            return StatusText(text=str(msg.text), severity=int(msg.severity),
                              received_s=received_s)
        return None

    def _decode_unknown_esc(self, packet: bytes, received_s: float) -> EscRpm | None:
        """ESC_STATUS from the raw MAVLink 2 packet pymavlink hands over as unknown."""
        if len(packet) < MAVLINK2_HEADER or packet[0] != MAVLINK2_MAGIC:
            return None
        if packet[5] != self._target:
            return None
        return _decode_esc_status(packet[MAVLINK2_HEADER:MAVLINK2_HEADER + packet[1]],
                                  received_s)

    @staticmethod
    def _velocity_ned(msg) -> np.ndarray:
        velocity = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if msg.child_frame_id == mavutil.mavlink.MAV_FRAME_BODY_FRD:
            return quat_to_matrix(np.array(msg.q, dtype=float)) @ velocity
        return velocity
