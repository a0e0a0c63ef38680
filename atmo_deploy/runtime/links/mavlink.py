"""The MAVLink 2 link (pymavlink): :class:`MavlinkLink`, a
:class:`atmo_deploy.runtime.links.VehicleLink`.

It speaks MAVLink as the emulator (``atmo-hil serve``, docs/mavlink.md) and PX4 <= 1.13 do:
direct motors in SET_ACTUATOR_CONTROL_TARGET, which PX4 >= 1.14 ignores (fly those over
``--link dds``, docs/dds.md). The emulator's tilt channel rides on the same message
(controls[4]) and comes back as DEBUG_VECT "TILT".

It trusts only its vehicle (docs/security.md): the first HEARTBEAT of an autopilot (system
``target_system``, component 1) locks the link onto that system, component and UDP endpoint;
everything else is dropped and counted by reason (:meth:`MavlinkLink.rejected_messages`), and a
second autopilot's HEARTBEAT is reported once as a :class:`LinkNotice`. Each UDP datagram is
parsed on its own, and one :meth:`MavlinkLink.poll` reads at most
:data:`MAX_DATAGRAMS_PER_POLL` datagrams, so a flood cannot keep the control loop in the
socket. With ``signing_key`` every frame sent is signed (MAVLink 2 signing, pymavlink) and only
correctly signed frames are accepted, with no unsigned exception.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from collections import Counter
from collections.abc import Iterator

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from atmo_deploy.errors import AtmoError
from atmo_deploy.frames import quat_to_matrix
from atmo_deploy.px4.commands import CommandId
from atmo_deploy.px4.modes import FlightMode, LandedState
from atmo_deploy.runtime.links import (
    LINKS,
    AppliedMotors,
    CommandAck,
    EscRpm,
    Heartbeat,
    Landed,
    LinkEvent,
    LinkNotice,
    Odometry,
    ParamValue,
    RcChannels,
    StatusText,
    SysStatus,
    TiltFeedback,
    VehicleLink,
    VehicleTime,
)
from atmo_deploy.signing import (
    MessageSigning,
    SigningState,
    is_signed_frame,
    is_unknown,
    rejected_by_signing,
)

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
#: Datagrams one :meth:`MavlinkLink.poll` reads at most; the rest waits for the next poll (the
#: control loop polls every millisecond), so a flood costs each poll a bounded time.
MAX_DATAGRAMS_PER_POLL = 64
#: The longest MAVLink 2 frame (B), signed; a longer datagram is not one frame.
MAX_FRAME_BYTES = 280
#: Our link id in the signatures we send (MAVLink signing stream: link, system, component).
SIGNING_LINK_ID = 1
#: Reasons in :meth:`MavlinkLink.rejected_messages` (plus signing's unsigned, bad_signature,
#: replay).
REJECT_OTHER_ENDPOINT = "other_endpoint"
REJECT_OTHER_SYSTEM = "other_system"
REJECT_OTHER_COMPONENT = "other_component"
REJECT_BEFORE_LOCK = "before_vehicle_heartbeat"
REJECT_BAD_FRAME = "bad_frame"


def _decode_esc_status(payload: bytes, received_s: float) -> EscRpm:
    """ESC_STATUS from its MAVLink 2 payload (trailing zeros truncated on the wire)."""
    time_us, *rest = _ESC_STATUS.unpack(payload[:_ESC_STATUS.size].ljust(_ESC_STATUS.size, b"\0"))
    return EscRpm(time_us=int(time_us), rpm=np.array(rest[:4], dtype=float),
                  received_s=received_s)


def _source(msg) -> tuple[int, int]:
    """(system, component) of a frame; pymavlink leaves an unknown-id frame's header unset,
    so those are read from the frame (bytes 5 and 6 of a MAVLink 2 header)."""
    if is_unknown(msg):
        frame = bytes(msg.get_msgbuf())
        return (frame[5], frame[6]) if len(frame) >= MAVLINK2_HEADER else (0, 0)
    return msg.get_srcSystem(), msg.get_srcComponent()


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
        target_system: the vehicle's MAVLink system id (``--vehicle-system``).
        signing_key: the vehicle's 32-byte MAVLink 2 signing key, or None (then a vehicle
            that signs is refused at its first HEARTBEAT).
    """

    name = "mavlink"

    def __init__(self, url: str, target_system: int = 1,
                 signing_key: bytes | None = None) -> None:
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
        self._tilt_rate = 0.0
        self._tilt: TiltFeedback | None = None
        self.url = url
        self._mav = self._conn.mav
        self._mav.robust_parsing = True
        self._signing: MessageSigning | None = None
        if signing_key is not None:  # no unsigned exceptions: HEARTBEAT carries armed/mode
            self._signing = MessageSigning(SigningState(signing_key), SIGNING_LINK_ID,
                                           allowlist={})
            self._signing.attach(self._mav)
        self._udp = self._conn.port if isinstance(self._conn, mavutil.mavudp) else None
        if self._udp is not None:
            self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._vehicle: tuple[int, int] | None = None  # (system, component) locked onto
        self._endpoint: tuple[str, int] | None = None  # its UDP address
        self._rejected: Counter[str] = Counter()
        self._notices: list[LinkNotice] = []
        self._other_autopilots: set[tuple[object, int]] = set()
        self._scratch = mavutil.mavlink.MAVLink(None)  # reads other endpoints' heartbeats
        self._scratch.robust_parsing = True

    @property
    def vehicle(self) -> tuple[int, int, tuple[str, int] | None] | None:
        """(system, component, UDP endpoint) the link locked onto, or None before."""
        if self._vehicle is None:
            return None
        return (*self._vehicle, self._endpoint)

    def rejected_messages(self) -> dict[str, int]:
        """Frames (or datagrams, for ``other_endpoint``) dropped so far, by reason."""
        counts = Counter(self._rejected)
        if self._signing is not None:
            counts.update(self._signing.rejected)
        return dict(sorted(counts.items()))

    def poll(self, timeout_s: float) -> Iterator[LinkEvent]:
        fd = self._fileno()
        if fd is not None and timeout_s > 0.0:
            select.select([fd], [], [], timeout_s)
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                messages = self._receive()
            except (OSError, ConnectionError):
                return
            if messages is None:
                return
            received_s = time.perf_counter()
            for msg in messages:
                event = self._decode(msg, received_s)
                if isinstance(event, TiltFeedback):
                    self._tilt = event  # the tilt channel, read through tilt_feedback()
                elif event is not None:
                    yield event
            while self._notices:
                yield self._notices.pop(0)

    # ------------------------------------------------------------------ receive path
    def _receive(self) -> list | None:
        """The admitted frames of the next datagram (UDP) or message (serial, TCP); None when
        nothing is waiting."""
        if self._udp is None:
            msg = self._conn.recv_msg()
            if msg is None:
                return None
            return self._admit([msg], None)
        try:
            data, address = self._udp.recvfrom(MAX_FRAME_BYTES + 1)
        except (BlockingIOError, InterruptedError):
            return None
        if self._endpoint is not None and address != self._endpoint:
            self._rejected[REJECT_OTHER_ENDPOINT] += 1
            self._watch_other_autopilot(data, address)
            return []
        if len(data) > MAX_FRAME_BYTES or not data or data[0] != MAVLINK2_MAGIC:
            self._rejected[REJECT_BAD_FRAME] += 1
            return []
        self._check_signing_matches(data)
        self._mav.buf = bytearray()  # each datagram stands alone
        self._mav.buf_index = 0
        self._mav.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises bare MAVError/struct errors on corrupt frames
            messages = []
        if not messages:
            self._rejected[REJECT_BAD_FRAME] += 1
        return self._admit(messages, address)

    def _admit(self, messages: list, address: tuple[str, int] | None) -> list:
        """The frames of the vehicle, correctly signed when signing is on; counts the rest."""
        admitted = []
        for msg in messages:
            if rejected_by_signing(msg):
                continue  # counted by the signing gate
            if msg.get_type() == "BAD_DATA":
                self._rejected[REJECT_BAD_FRAME] += 1
                continue
            if self._signing is not None and is_unknown(msg) and \
                    not self._signing.admit_unknown(msg):
                continue
            source = _source(msg)
            if self._vehicle is None and self._is_autopilot_heartbeat(msg, self._target):
                self._lock_on(msg, source, address)
            if self._vehicle is None:
                self._rejected[REJECT_BEFORE_LOCK] += 1
            elif source != self._vehicle:
                if self._is_autopilot_heartbeat(msg, None):
                    self._notice_autopilot(source[0], address)
                self._rejected[REJECT_OTHER_SYSTEM if source[0] != self._vehicle[0]
                               else REJECT_OTHER_COMPONENT] += 1
            else:
                admitted.append(msg)
        return admitted

    @staticmethod
    def _is_autopilot_heartbeat(msg, system: int | None) -> bool:
        return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPONENT
                and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
                and (system is None or msg.get_srcSystem() == system))

    def _lock_on(self, msg, source: tuple[int, int], address: tuple[str, int] | None) -> None:
        if self._signing is None and is_signed_frame(msg.get_msgbuf()):
            raise AtmoError(f"the vehicle (system {source[0]}) signs its MAVLink messages; "
                            "give its key with --signing-key FILE (docs/security.md)")
        self._vehicle = source
        self._endpoint = address
        if address is not None:  # replies and setpoints go to the vehicle only from now on
            self._conn.clients = {address}
            self._conn.clients_last_alive = {address: time.time()}
            self._conn.last_address = address
        where = f" at udp {address[0]}:{address[1]}" if address is not None else ""
        self._notices.append(LinkNotice(
            "vehicle", f"locked onto system {source[0]} component {source[1]}{where}"
            f"{', signed' if self._signing is not None else ''}", time.perf_counter()))

    def _check_signing_matches(self, data: bytes) -> None:
        """Before lock-on: an unsigned HEARTBEAT of our autopilot while we have a key means the
        vehicle does not sign (its key is not set): refuse with that cause."""
        if (self._vehicle is None and self._signing is not None and not is_signed_frame(data)
                and len(data) >= MAVLINK2_HEADER and data[5] == self._target
                and data[6] == AUTOPILOT_COMPONENT and data[7:10] == b"\0\0\0"):
            raise AtmoError(f"the vehicle (system {self._target}) sends unsigned MAVLink but "
                            "--signing-key was given: set its key first (docs/security.md)")

    def _watch_other_autopilot(self, data: bytes, address: tuple[str, int]) -> None:
        """An autopilot HEARTBEAT from another endpoint is reported once per address and
        system (the header is read first; only a HEARTBEAT of a component 1 is parsed)."""
        if (len(data) < MAVLINK2_HEADER or data[0] != MAVLINK2_MAGIC or data[7:10] != b"\0\0\0"
                or data[6] != AUTOPILOT_COMPONENT or (address, data[5]) in self._other_autopilots):
            return
        self._scratch.buf = bytearray()
        self._scratch.buf_index = 0
        self._scratch.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
        try:
            messages = self._scratch.parse_buffer(data) or []
        except Exception:  # corrupt: nothing to report
            return
        if any(self._is_autopilot_heartbeat(m, None) for m in messages):
            self._notice_autopilot(data[5], address)

    def _notice_autopilot(self, system: int, address: tuple[str, int] | None) -> None:
        if (address, system) in self._other_autopilots:
            return
        self._other_autopilots.add((address, system))
        where = f" at udp {address[0]}:{address[1]}" if address is not None else ""
        self._notices.append(LinkNotice(
            "second_autopilot", f"HEARTBEAT of another autopilot, system {system}{where}; "
            "ignored", time.perf_counter()))

    def send_actuators(self, time_us: int, motors: np.ndarray) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: motors in controls[0..3], the tilt rate last
        given to :meth:`send_tilt_rate` in controls[4]."""
        controls = [0.0] * 8
        controls[:4] = [float(m) for m in motors]
        controls[TILT_RATE_CONTROL_INDEX] = self._tilt_rate
        self._conn.mav.set_actuator_control_target_send(
            int(time_us), 0, self._target, AUTOPILOT_COMPONENT, controls)

    def stop_actuators(self) -> None:
        """MAVLink has no stop value: the stream simply ends, and the vehicle's stream-loss
        rule takes over (docs/mavlink.md)."""
        self._tilt_rate = 0.0

    def send_tilt_rate(self, time_us: int, rate: float) -> None:
        """Kept for controls[4] of the next :meth:`send_actuators` (same message)."""
        self._tilt_rate = float(rate)

    def take_off(self, height_m: float) -> CommandId:
        """PARAM_SET MIS_TAKEOFF_ALT, then MAV_CMD_NAV_TAKEOFF with all params NaN (as
        MAVSDK): PX4 climbs to ``MIS_TAKEOFF_ALT`` above home, then holds. Both leave in this
        order on one connection, so the vehicle has the height before the command."""
        self._conn.mav.param_set_send(self._target, AUTOPILOT_COMPONENT, b"MIS_TAKEOFF_ALT",
                                      float(height_m), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        return self._command(CommandId.NAV_TAKEOFF, *(float("nan"),) * 7)

    def land(self) -> CommandId:
        """Land in place: DO_SET_MODE AUTO.LAND (what a ground station sends)."""
        return self.set_mode(FlightMode.LAND)

    def _command(self, command: CommandId, *params: float) -> CommandId:
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        self._conn.mav.command_long_send(self._target, AUTOPILOT_COMPONENT, int(command), 0,
                                         *values)
        return command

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
        """The event of an admitted frame (all from the vehicle)."""
        kind = msg.get_type()
        if kind == ESC_STATUS_TYPE:
            return self._decode_unknown_esc(bytes(msg.data), received_s)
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
            return Heartbeat(armed=armed, mode=FlightMode.from_custom_mode(int(msg.custom_mode)),
                             received_s=received_s)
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


LINKS["mavlink"] = MavlinkLink
