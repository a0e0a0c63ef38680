"""The emulator's MAVLink 2 endpoint: PX4 impersonation over UDP (see ``docs/mavlink.md``).

Receives and dispatches commands, parameters and actuator setpoints; schedules the telemetry
streams on vehicle time; applies the scenario's link faults in both directions. Conversion
from the emulator's ENU/FLU state to NED/FRD happens here, through :mod:`atmo_deploy.frames`.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from atmo_deploy.errors import AtmoError
from atmo_deploy.frames import (
    enu_to_ned,
    flu_to_frd,
    ned_to_geodetic,
    quat_enu_flu_to_ned_frd_one,
)
from atmo_deploy.hil.commander import (
    ACCEPTED,
    DENIED,
    ORIGIN_ALTITUDE_AMSL,
    ORIGIN_LAT_DEG,
    ORIGIN_LON_DEG,
    SEVERITY_WARNING,
    UNSUPPORTED,
    Message,
)
from atmo_deploy.hil.link_faults import FaultyChannel
from atmo_deploy.hil.px4_modes import mode_from_command
from atmo_deploy.hil.px4_params import encode_param_value

if TYPE_CHECKING:
    from atmo_deploy.hil.emulator import Emulator

SYSTEM_ID = 1
COMPONENT_ID = 1
#: A peer that sent nothing for this long (wall s) stops receiving telemetry.
PEER_TIMEOUT_S = 10.0
#: A client whose HEARTBEAT is older than this (wall s) is reported lost in the log.
CLIENT_TIMEOUT_S = 3.0
#: Packets read per physics step at most; a flood beyond it is left to the kernel.
MAX_PACKETS_PER_STEP = 500
FORCE_ARM_MAGIC = 21196
BATTERY_VOLTAGE_V = 16.0

# SYS_STATUS sensor bits
_SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_AHRS
            | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
_ALWAYS_HEALTHY = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
                   | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                 | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
FLIGHT_SW_VERSION = 0x010F00FF

MSG_ESC_STATUS = 291
MAVLINK2_MAGIC = bytes([mavlink2.PROTOCOL_MARKER_V2])


class EscStatusMessage(mavlink2.MAVLink_message):
    """ESC_STATUS (291) as in upstream MAVLink ``common.xml``; pymavlink 2.4.50 lacks it."""

    id = MSG_ESC_STATUS
    msgname = "ESC_STATUS"
    fieldnames: ClassVar[list[str]] = ["index", "time_usec", "rpm", "voltage", "current"]
    ordered_fieldnames: ClassVar[list[str]] = ["time_usec", "rpm", "voltage", "current", "index"]
    crc_extra = 10
    unpacker = struct.Struct("<Q4i4f4fB")

    def __init__(self, index: int, time_usec: int, rpm: list[int], voltage: list[float],
                 current: list[float]) -> None:
        mavlink2.MAVLink_message.__init__(self, MSG_ESC_STATUS, "ESC_STATUS")
        self._fieldnames = self.fieldnames
        self.index, self.time_usec = index, time_usec
        self.rpm, self.voltage, self.current = rpm, voltage, current

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        """Serialise into a MAVLink 2 frame with ``mav``'s sequence and ids."""
        payload = self.unpacker.pack(self.time_usec, *self.rpm, *self.voltage, *self.current,
                                     self.index)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


@dataclass
class Stream:
    """One periodic message: interval (µs, vehicle time; 0 = off) and next due time."""

    default_interval_us: int
    interval_us: int
    next_us: int = 0


def _parse_endpoint(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise AtmoError(f"{what} must be HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise AtmoError(f"{what} has a bad port in {text!r}") from None
    if not 0 <= number <= 65535:
        raise AtmoError(f"{what} port out of range in {text!r}")
    return host, number


def parse_mavlink_url(url: str, bind: str) -> tuple[tuple[str, int], tuple[str, int] | None]:
    """(local address to bind, remote address to send to or None) of a ``--mavlink`` URL."""
    for scheme in ("udpout://", "udpin://"):
        if url.startswith(scheme):
            endpoint = _parse_endpoint(url[len(scheme):], "--mavlink")
            if scheme == "udpin://":
                return endpoint, None
            return _parse_endpoint(bind, "--mavlink-bind"), endpoint
    raise AtmoError(f"--mavlink must be udpout://HOST:PORT or udpin://HOST:PORT, got {url!r}")


class MavlinkServer:
    """UDP MAVLink endpoint of one emulator; see ``docs/mavlink.md`` for the contract."""

    def __init__(self, emulator: Emulator, url: str, bind: str) -> None:
        local, self._remote = parse_mavlink_url(url, bind)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self._sock.bind(local)
        except OSError as error:
            self._sock.close()
            raise AtmoError(f"cannot listen on udp {local[0]}:{local[1]}: "
                            f"{error.strerror}") from None
        self._sock.setblocking(False)
        self._poller = select.poll()
        self._poller.register(self._sock, select.POLLIN)
        self.local_address = self._sock.getsockname()
        self._mav = mavlink2.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self._mav.robust_parsing = True
        self._peers: dict[tuple[str, int], float] = {}
        self._clients: dict[int, float] = {}
        scenario = emulator.config.scenario
        seed = np.random.SeedSequence([scenario.seed, 0x4D41564C])
        rng_out, rng_in = (np.random.default_rng(s) for s in seed.spawn(2))
        self._outgoing: FaultyChannel[bytes] = FaultyChannel(scenario.telemetry, rng_out)
        self._incoming: FaultyChannel[tuple[bytes, tuple[str, int]]] = FaultyChannel(
            scenario.commands, rng_in)
        self.stats = {"received": 0, "bad": 0, "ignored": 0, "sent": 0, "send_errors": 0}
        self._senders: dict[int, Callable[[Emulator], mavlink2.MAVLink_message | None]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mavlink2.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            MSG_ESC_STATUS: self._esc_status,
            mavlink2.MAVLINK_MSG_ID_DEBUG_VECT: self._tilt,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        rates_hz = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
            mavlink2.MAVLINK_MSG_ID_ODOMETRY: 100.0,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
            mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 50.0,
            MSG_ESC_STATUS: 100.0,
            mavlink2.MAVLINK_MSG_ID_DEBUG_VECT: 100.0,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        }
        self._streams = {msg_id: Stream(round(1e6 / hz), round(1e6 / hz))
                         for msg_id, hz in rates_hz.items()}
        self._step_us = emulator.physics.dt_us
        self._ned_cache: tuple[int, dict[str, np.ndarray]] | None = None
        self._blocked = False
        self._next_stream_us = 0

    # ----------------------------------------------------------------- I/O
    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def idle(self, emulator: Emulator, seconds: float) -> None:
        """Wait up to ``seconds`` (wall) for packets and handle those that arrive."""
        try:
            readable = self._poller.poll(max(seconds, 0.0) * 1000.0)
        except OSError:
            return
        if readable:
            self._receive(emulator)

    def service(self, emulator: Emulator) -> None:
        """Once per physics step: read packets, apply delayed ones, send what is due."""
        self._blocked = emulator.telemetry_blocked()
        self._receive(emulator)
        now_us = emulator.time_us
        for data, address in self._incoming.due(now_us):
            self._handle_packet(emulator, data, address)
        if emulator.commander.messages or emulator.commander.events:
            self._flush_messages(emulator)
        if now_us >= self._next_stream_us:
            self._send_streams(emulator, now_us)
        if emulator.commander.home_changed:
            emulator.commander.home_changed = False
            self._send_now(emulator, mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
        for data in self._outgoing.due(now_us):
            self._transmit(data)

    def _send_streams(self, emulator: Emulator, now_us: int) -> None:
        next_us = None
        for msg_id, stream in self._streams.items():
            if stream.interval_us <= 0:
                continue
            if now_us >= stream.next_us:
                message = self._senders[msg_id](emulator)
                if message is not None:
                    self._send(emulator, message)
                stream.next_us = max(stream.next_us + stream.interval_us, now_us + 1)
            next_us = stream.next_us if next_us is None else min(next_us, stream.next_us)
        self._next_stream_us = now_us + 1_000_000 if next_us is None else next_us

    def _receive(self, emulator: Emulator) -> None:
        if not self._poller.poll(0):
            return
        for _ in range(MAX_PACKETS_PER_STEP):
            try:
                data, address = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a vanished peer, and the like
                continue
            passed = self._incoming.admit((data, address), emulator.time_us)
            if passed is not None:
                self._handle_packet(emulator, data, address)

    def _handle_packet(self, emulator: Emulator, data: bytes, address: tuple[str, int]) -> None:
        if data[:1] != MAVLINK2_MAGIC:  # MAVLink 2 only: a datagram starts with a frame
            self.stats["bad"] += 1
            return
        # each datagram stands alone: a truncated frame must not swallow the next datagram
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises bare MAVError/struct errors on corrupt frames
            self.stats["bad"] += 1
            return
        valid = False
        for message in messages:
            if message.get_type() == "BAD_DATA" or message.get_msgbuf()[:1] != MAVLINK2_MAGIC:
                self.stats["bad"] += 1
                continue
            valid = True
            self.stats["received"] += 1
            self._dispatch(emulator, message)
        if valid:
            self._peers[address] = time.monotonic()

    def _destinations(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        stale = [peer for peer, seen in self._peers.items() if now - seen > PEER_TIMEOUT_S]
        for peer in stale:
            del self._peers[peer]
        out = list(self._peers)
        if self._remote is not None and self._remote not in self._peers:
            out.append(self._remote)
        return out

    def _send(self, emulator: Emulator, message: mavlink2.MAVLink_message) -> None:
        if self._blocked:
            return
        data = message.pack(self._mav)
        passed = self._outgoing.admit(data, emulator.time_us)
        if passed is not None:
            self._transmit(passed)

    def _transmit(self, data: bytes) -> None:
        for address in self._destinations():
            try:
                self._sock.sendto(data, address)
                self.stats["sent"] += 1
            except OSError:
                self.stats["send_errors"] += 1

    def _send_now(self, emulator: Emulator, msg_id: int) -> bool:
        sender = self._senders.get(msg_id)
        if sender is None:
            return False
        message = sender(emulator)
        if message is not None:
            self._send(emulator, message)
        return True

    def _flush_messages(self, emulator: Emulator) -> None:
        commander = emulator.commander
        for item in commander.messages:
            self._send(emulator, self._mav.statustext_encode(item.severity,
                                                              item.text.encode("ascii")))
        commander.messages.clear()
        if emulator.log is not None:
            for kind, detail in commander.events:
                emulator.log.record_event(emulator.time_us, kind, detail)
        commander.events.clear()

    # ----------------------------------------------------------------- incoming
    def _dispatch(self, emulator: Emulator, message: mavlink2.MAVLink_message) -> None:
        kind = message.get_type()
        if kind == "SET_ACTUATOR_CONTROL_TARGET":
            self._actuator_target(emulator, message)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(emulator, message)
        elif kind == "HEARTBEAT":
            system = message.get_srcSystem()
            if system not in self._clients:
                emulator.commander.events.append(("client", f"system {system} connected"))
            self._clients[system] = time.monotonic()
        elif kind.startswith("PARAM_"):
            self._param(emulator, message)
        elif kind == "TIMESYNC":
            if message.tc1 == 0:
                self._send(emulator, self._mav.timesync_encode(
                    emulator.time_us * 1000, message.ts1, message.get_srcSystem(),
                    message.get_srcComponent()))
        elif kind == "MISSION_REQUEST_LIST":
            self._send(emulator, self._mav.mission_count_encode(
                message.get_srcSystem(), message.get_srcComponent(), 0,
                message.mission_type))
        else:
            self.stats["ignored"] += 1

    @staticmethod
    def _for_us(message: mavlink2.MAVLink_message) -> bool:
        return message.target_system in (0, SYSTEM_ID)

    def _actuator_target(self, emulator: Emulator, message: mavlink2.MAVLink_message) -> None:
        if not self._for_us(message) or message.group_mlx != 0:
            self.stats["ignored"] += 1
            return
        controls = np.asarray(message.controls, dtype=float)
        emulator.commander.actuator_target(controls, int(message.time_usec), emulator.time_s)
        if emulator.log is not None:
            emulator.log.record_command(emulator.time_us, int(message.time_usec), controls)

    def _command(self, emulator: Emulator, message: mavlink2.MAVLink_message) -> None:
        if not self._for_us(message):
            return
        if message.get_type() == "COMMAND_LONG":
            params = [message.param1, message.param2, message.param3, message.param4,
                      message.param5, message.param6, message.param7]
        else:
            params = [message.param1, message.param2, message.param3, message.param4,
                      float(message.x), float(message.y), message.z]
        result = self._run_command(emulator, int(message.command), params)
        self._flush_messages(emulator)  # a denial's STATUSTEXT goes out before its ACK
        self._send(emulator, self._mav.command_ack_encode(
            message.command, result, 0, 0, message.get_srcSystem(),
            message.get_srcComponent()))

    def _run_command(self, emulator: Emulator, command: int, p: list[float]) -> int:
        commander, now, estimate = emulator.commander, emulator.time_s, emulator.estimate
        if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_ARM_MAGIC
            if p[0] == 1.0:
                return commander.arm(now, estimate, force)
            if p[0] == 0.0:
                return commander.disarm(force)
            return DENIED
        if command == mavlink2.MAV_CMD_DO_SET_MODE:
            mode = mode_from_command(p[1], p[2]) if int(_finite(p[0])) & 1 else None
            if mode is None:
                commander.messages.append(Message(SEVERITY_WARNING, "Mode not available (no RC)"))
                return DENIED
            return commander.set_mode(mode, now, estimate)
        if command == mavlink2.MAV_CMD_NAV_TAKEOFF:
            return commander.takeoff(p[6], now, estimate)
        if command == mavlink2.MAV_CMD_NAV_LAND:
            return commander.land(now, estimate)
        if command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            return ACCEPTED if self._send_now(emulator, int(_finite(p[0]))) else UNSUPPORTED
        if command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(_finite(p[0])), p[1])
        if command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_now(emulator, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return ACCEPTED
        return UNSUPPORTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        stream = self._streams.get(msg_id)
        if stream is None or not math.isfinite(interval_us):
            return UNSUPPORTED
        if interval_us < 0:
            stream.interval_us = 0
        elif interval_us == 0:
            stream.interval_us = stream.default_interval_us
        else:
            steps = max(1, math.ceil(interval_us / self._step_us - 1e-9))
            stream.interval_us = steps * self._step_us
        self._next_stream_us = 0
        return ACCEPTED

    def _param(self, emulator: Emulator, message: mavlink2.MAVLink_message) -> None:
        params = emulator.params
        kind = message.get_type()
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(message):
                for index in range(len(params)):
                    self._send(emulator, self._param_value(emulator, params.name_at(index)))
            return
        if kind == "PARAM_REQUEST_READ":
            if not self._for_us(message):
                return
            name = params.name_at(message.param_index) if message.param_index >= 0 else \
                message.param_id
            if name is not None and params.spec(name) is not None:
                self._send(emulator, self._param_value(emulator, name))
            return
        if kind == "PARAM_SET" and self._for_us(message):
            name = message.param_id
            if params.spec(name) is None:
                return
            if params.set_from_wire(name, message.param_value, message.param_type):
                emulator.commander.events.append(("param", f"{name}={params[name]:g}"))
            self._send(emulator, self._param_value(emulator, name))

    def _param_value(self, emulator: Emulator, name: str) -> mavlink2.MAVLink_message:
        params = emulator.params
        spec = params.spec(name)
        return self._mav.param_value_encode(
            name.encode("ascii"), encode_param_value(params[name], spec.param_type),
            spec.param_type, len(params), params.index_of(name))

    # ----------------------------------------------------------------- outgoing
    def _ned(self, emulator: Emulator) -> dict[str, np.ndarray] | None:
        """The estimate in PX4 frames, converted once per step."""
        estimate = emulator.estimate
        if estimate is None:
            return None
        if self._ned_cache is None or self._ned_cache[0] != emulator.time_us:
            self._ned_cache = (emulator.time_us, {
                "position": enu_to_ned(estimate.position_enu),
                "velocity": enu_to_ned(estimate.velocity_enu),
                "quat": quat_enu_flu_to_ned_frd_one(estimate.quat_enu_flu),
                "rates": flu_to_frd(estimate.rates_flu),
            })
        return self._ned_cache[1]

    def _forget_silent_clients(self, emulator: Emulator) -> None:
        now = time.monotonic()
        for system in [s for s, seen in self._clients.items() if now - seen > CLIENT_TIMEOUT_S]:
            del self._clients[system]
            emulator.commander.events.append(("client", f"system {system} lost (no heartbeat)"))

    def _heartbeat(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        self._forget_silent_clients(emulator)
        commander = emulator.commander
        base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | \
            mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if commander.mode.is_auto:
            base_mode |= mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
        if commander.armed:
            base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if commander.failsafe:
            status = mavlink2.MAV_STATE_CRITICAL
        elif commander.armed:
            status = mavlink2.MAV_STATE_ACTIVE
        else:
            status = mavlink2.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR,
                                          mavlink2.MAV_AUTOPILOT_PX4, base_mode,
                                          commander.mode.custom_mode, status)

    def _sys_status(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        estimate = emulator.estimate
        health = _ALWAYS_HEALTHY
        if estimate is not None and estimate.ready:
            health |= (mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                       | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
        received = max(self.stats["received"] + self.stats["bad"], 1)
        drop_rate = min(10000, round(10000 * self.stats["bad"] / received))
        return self._mav.sys_status_encode(_SENSORS, _SENSORS, health, 0,
                                           round(BATTERY_VOLTAGE_V * 1000), -1, 100, drop_rate,
                                           self.stats["bad"] & 0xFFFF, 0, 0, 0, 0)

    def _system_time(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        return self._mav.system_time_encode(round(time.time() * 1e6),
                                            (emulator.time_us // 1000) & 0xFFFFFFFF)

    def _odometry(self, emulator: Emulator) -> mavlink2.MAVLink_message | None:
        ned = self._ned(emulator)
        if ned is None:
            return None
        estimate = emulator.estimate
        pose_cov = [0.0] * 21
        velocity_cov = [math.nan] * 21
        # ENU -> NED swaps the x and y variances; body-axis variances are sign-free
        position_var = estimate.position_var[[1, 0, 2]]
        for k, variance in zip((0, 6, 11, 15, 18, 20),
                               (*position_var, *estimate.attitude_var), strict=True):
            pose_cov[k] = float(variance)
        for k, variance in zip((0, 6, 11), estimate.velocity_var[[1, 0, 2]], strict=True):
            velocity_cov[k] = float(variance)
        p, v, q, w = ned["position"], ned["velocity"], ned["quat"], ned["rates"]
        return self._mav.odometry_encode(
            round(estimate.time_s * 1e6), mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_LOCAL_NED, p[0], p[1], p[2], list(q), v[0], v[1], v[2],
            w[0], w[1], w[2], pose_cov, velocity_cov, estimate.reset_counter & 0xFF,
            mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if estimate.ready else 0)

    def _attitude_quaternion(self, emulator: Emulator) -> mavlink2.MAVLink_message | None:
        ned = self._ned(emulator)
        if ned is None:
            return None
        q, w = ned["quat"], ned["rates"]
        return self._mav.attitude_quaternion_encode(
            _boot_ms(emulator.estimate.time_s), q[0], q[1], q[2], q[3], w[0], w[1], w[2],
            [0.0, 0.0, 0.0, 0.0])

    def _local_position(self, emulator: Emulator) -> mavlink2.MAVLink_message | None:
        ned = self._ned(emulator)
        if ned is None:
            return None
        p, v = ned["position"], ned["velocity"]
        return self._mav.local_position_ned_encode(_boot_ms(emulator.estimate.time_s),
                                                   p[0], p[1], p[2], v[0], v[1], v[2])

    def _actuator_output_status(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        physics = emulator.physics
        outputs = [0.0] * 32
        outputs[0:4] = [float(u) for u in physics.applied_motors]
        outputs[4] = physics.applied_tilt_rate
        return self._mav.actuator_output_status_encode(physics.time_us - physics.dt_us,
                                                       0x1F, outputs)

    def _esc_status(self, emulator: Emulator) -> EscStatusMessage:
        rpm = [round(r) for r in emulator.physics.esc_rpm().tolist()]
        return EscStatusMessage(0, emulator.time_us, rpm, [BATTERY_VOLTAGE_V] * 4, [0.0] * 4)

    def _tilt(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        encoder = emulator.encoder
        return self._mav.debug_vect_encode(b"TILT", round(encoder.time_s * 1e6), encoder.angle,
                                           encoder.rate, emulator.physics.applied_tilt_rate)

    def _extended_sys_state(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        return self._mav.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, emulator.commander.landed_state.value)

    def _home_position(self, emulator: Emulator) -> mavlink2.MAVLink_message | None:
        home_enu = emulator.commander.home_enu
        if home_enu is None:
            if emulator.estimate is None or not emulator.estimate.ready:
                return None
            home_enu = emulator.estimate.position_enu
        home = enu_to_ned(home_enu)
        lat, lon, alt = ned_to_geodetic(home, ORIGIN_LAT_DEG, ORIGIN_LON_DEG,
                                        ORIGIN_ALTITUDE_AMSL)
        return self._mav.home_position_encode(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000), home[0], home[1], home[2],
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, emulator.time_us)

    def _autopilot_version(self, emulator: Emulator) -> mavlink2.MAVLink_message:
        seed = emulator.config.scenario.seed
        return self._mav.autopilot_version_encode(
            _CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            seed & 0xFFFFFFFFFFFFFFFF, [0] * 18)


def _boot_ms(time_s: float) -> int:
    return round(time_s * 1000) & 0xFFFFFFFF


def _finite(value: float) -> float:
    return value if math.isfinite(value) else -1.0
