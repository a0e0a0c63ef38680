"""The link between the companion computer and the flight controller: the seam.

:class:`VehicleLink` is all the flight sequence sees. It speaks verbs (``arm``, ``take_off``,
``set_mode``, ``land``, ``disarm``, ``send_actuators``, ``stop_actuators``) and yields the typed
events below, in PX4's frames (NED world / FRD body) and µs of vehicle time. Each command verb
returns the PX4 command id (:class:`atmo_deploy.px4.commands.CommandId`) whose
:class:`CommandAck` confirms it, so the sequence never needs a wire number of its own.

Implementations (plugins, chosen by :func:`open_link`):

- :mod:`atmo_deploy.runtime.links.mavlink`: MAVLink 2 (pymavlink), as ``atmo-hil serve`` and
  PX4 <= 1.13 speak it.
- :mod:`atmo_deploy.runtime.links.dds`: uXRCE-DDS (cyclonedds), as PX4 >= 1.15 + MicroXRCEAgent
  speak it.

A new link subclasses :class:`VehicleLink`, and registers a factory in :data:`LINKS`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Union

import numpy as np

from atmo_deploy.px4.commands import FORCE_DISARM, CommandId, CommandResult
from atmo_deploy.px4.modes import FlightMode, LandedState

__all__ = [
    "LINKS", "AppliedMotors", "CommandAck", "EscRpm", "FlightMode", "Heartbeat", "Landed",
    "LandedState", "LinkEvent", "LinkFault", "LinkNotice", "Odometry", "ParamValue", "RcChannels",
    "StatusText", "SysStatus", "TiltFeedback", "VehicleLink", "VehicleTime", "open_link",
]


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
        raw: the sample's wire bytes when the link carries the flight log's own encoding
            (uXRCE-DDS: CDR of px4_msgs/VehicleOdometry), logged as they are; else None.
    """

    time_us: int
    position_ned: np.ndarray
    quat_ned_frd: np.ndarray
    velocity_ned: np.ndarray
    rates_frd: np.ndarray
    received_s: float
    raw: bytes | None = None


@dataclass(frozen=True)
class TiltFeedback:
    """Measured arm tilt: ``angle_rad`` (0 = quadrotor, pi/2 = drive) at ``time_us`` (µs,
    vehicle time), received at wall time ``received_s`` (s, ``time.perf_counter``).
    ``vehicle_stamped`` is False for an encoder on this computer (a RoboClaw), whose
    ``time_us`` comes from the vehicle-clock estimate and must not feed it back."""

    time_us: int
    angle_rad: float
    received_s: float
    vehicle_stamped: bool = True


@dataclass(frozen=True)
class Heartbeat:
    """The autopilot is alive: armed flag and flight mode (MAVLink HEARTBEAT, DDS
    VehicleStatus)."""

    armed: bool
    mode: FlightMode | None
    received_s: float


@dataclass(frozen=True)
class Landed:
    """The vehicle's land detector (EXTENDED_SYS_STATE, VehicleLandDetected)."""

    state: LandedState
    received_s: float


@dataclass(frozen=True)
class SysStatus:
    """``prearm_ok``: the vehicle's pre-arm checks pass (the estimate is ready)."""

    prearm_ok: bool
    received_s: float


@dataclass(frozen=True)
class CommandAck:
    """The answer to a command: ``command`` (PX4 command id) answered with ``result``."""

    command: int
    result: int
    received_s: float

    @property
    def accepted(self) -> bool:
        """The command was accepted."""
        return self.result == CommandResult.ACCEPTED


@dataclass(frozen=True)
class AppliedMotors:
    """Motor commands the vehicle applied, normalised, PX4 order, at ``time_us`` (µs);
    ``raw`` as :class:`Odometry` (CDR of px4_msgs/ActuatorMotors, or None)."""

    time_us: int
    controls: np.ndarray
    received_s: float
    raw: bytes | None = None


@dataclass(frozen=True)
class EscRpm:
    """ESC telemetry: ``rpm`` per motor (PX4 order) at ``time_us`` (µs, vehicle time);
    ``raw`` as :class:`Odometry` (CDR of px4_msgs/EscStatus, or None)."""

    time_us: int
    rpm: np.ndarray
    received_s: float
    raw: bytes | None = None


@dataclass(frozen=True)
class ParamValue:
    """A parameter's current value, as the vehicle reports it."""

    name: str
    value: float
    received_s: float


@dataclass(frozen=True)
class StatusText:
    """A text message from the vehicle (MAV_SEVERITY ``severity``)."""

    text: str
    severity: int
    received_s: float


@dataclass(frozen=True)
class RcChannels:
    """The pilot's transmitter, ``pwm_us[i]`` = channel i + 1 (µs, 0 = unused)."""

    pwm_us: tuple[int, ...]
    received_s: float


@dataclass(frozen=True)
class VehicleTime:
    """A bare vehicle-time stamp (µs) from a message that carries nothing else we use."""

    time_us: int
    received_s: float


@dataclass(frozen=True)
class LinkFault:
    """The link itself detected a fault the flight must fail safe on (``cause``: one line),
    for example the actuator stream stalling while the keep-alive would go on."""

    cause: str
    received_s: float


@dataclass(frozen=True)
class LinkNotice:
    """Something the link noticed that belongs in the flight log but needs no action
    (``kind``: one word, ``detail``: one line), e.g. a second autopilot on the link."""

    kind: str
    detail: str
    received_s: float


LinkEvent = Union[Odometry, TiltFeedback, Heartbeat, Landed, SysStatus,  # noqa: UP007
                  CommandAck, AppliedMotors, EscRpm, ParamValue, StatusText, RcChannels,
                  VehicleTime, LinkFault, LinkNotice]


class VehicleLink(ABC):
    """A connection to one flight controller. All methods are called from one thread.

    The command verbs send and return at once; they return the command id of the
    :class:`CommandAck` that confirms them (the caller retries until it arrives).
    """

    #: The link's name as ``--link`` spells it.
    name: str = ""

    @abstractmethod
    def poll(self, timeout_s: float) -> Iterator[LinkEvent]:
        """Wait up to ``timeout_s`` (wall s) for traffic, then yield the pending events in
        arrival order, decoding each only when asked for (so a consumer can act on an estimate
        before the rest of a burst is decoded)."""

    @abstractmethod
    def send_actuators(self, time_us: int, motors: np.ndarray) -> None:
        """Send one direct motor setpoint (and keep the offboard stream alive).

        Args:
            time_us: vehicle time of the state the command was computed from (µs).
            motors: normalised thrust commands in [0, 1], PX4 order (FR, RL, FL, RR).
        """

    @abstractmethod
    def stop_actuators(self) -> None:
        """Failsafe: the motors must stop following the companion at once; no actuator
        setpoint follows until the next :meth:`send_actuators`."""

    @abstractmethod
    def _command(self, command: CommandId, *params: float) -> CommandId:
        """Send PX4 vehicle command ``command`` with up to seven float ``params`` (the rest
        0), the link's own way (COMMAND_LONG, VehicleCommand); returns ``command``."""

    def arm(self) -> CommandId:
        """Ask the vehicle to arm."""
        return self._command(CommandId.COMPONENT_ARM_DISARM, 1.0)

    def disarm(self, force: bool = False) -> CommandId:
        """Ask the vehicle to disarm (``force``: even when it thinks it is flying)."""
        return self._command(CommandId.COMPONENT_ARM_DISARM, 0.0,
                             FORCE_DISARM if force else 0.0)

    @abstractmethod
    def take_off(self, height_m: float) -> CommandId:
        """Take off in the vehicle's own mode to ``height_m`` above home (m), then hold."""

    def set_mode(self, mode: FlightMode) -> CommandId:
        """Ask for a PX4 flight mode: DO_SET_MODE (custom-mode flag, main mode, sub mode),
        (1, 6) for Offboard."""
        return self._command(CommandId.DO_SET_MODE, *mode.set_mode_params)

    @abstractmethod
    def land(self) -> CommandId:
        """Ask the vehicle to land where it is."""

    @abstractmethod
    def send_heartbeat(self) -> None:
        """Tell the vehicle that the companion is alive (called about once a second)."""

    @abstractmethod
    def send_tilt_rate(self, time_us: int, rate: float) -> None:
        """The vehicle's own tilt channel (the emulator's): tilt rate as a fraction of the rate
        limit in [-1, 1] (+ = to drive), computed from the state of ``time_us`` (µs)."""

    #: the latest reading of the vehicle's own tilt channel (set by the link's receiver)
    _tilt: TiltFeedback | None = None

    def tilt_feedback(self) -> TiltFeedback | None:
        """The latest tilt angle the vehicle reported on its own tilt channel, or None."""
        return self._tilt

    def rejected_messages(self) -> dict[str, int]:
        """Incoming traffic the link dropped (not from its vehicle, badly signed, ...), by
        reason; the flight report and log carry it. Default: nothing counted."""
        return {}

    @abstractmethod
    def close(self) -> None:
        """Release the connection (idempotent)."""


#: ``--link`` name -> factory(options) of a :class:`VehicleLink`; each module registers itself
#: when imported by :func:`open_link`.
LINKS: dict[str, Callable[..., VehicleLink]] = {}
_LINK_MODULES = {"mavlink": "atmo_deploy.runtime.links.mavlink",
                 "dds": "atmo_deploy.runtime.links.dds"}


def link_names() -> tuple[str, ...]:
    """The ``--link`` choices."""
    return tuple(_LINK_MODULES)


def open_link(name: str, **options: object) -> VehicleLink:
    """Open the link called ``name`` (``mavlink``, ``dds``) with its own ``options``."""
    import importlib

    importlib.import_module(_LINK_MODULES[name])
    return LINKS[name](**options)
