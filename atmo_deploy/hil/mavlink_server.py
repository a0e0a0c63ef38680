"""The emulator's MAVLink 2 endpoint: PX4 impersonation over UDP (see ``docs/mavlink.md``).

Receives and dispatches commands, parameters and actuator setpoints; schedules the telemetry
streams (built by :mod:`atmo_deploy.hil.telemetry`) on vehicle time; applies the scenario's
link faults in both directions.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import select
import socket
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from atmo_deploy.errors import AtmoError
from atmo_deploy.hil.commander import (
    ACCEPTED,
    DENIED,
    SEVERITY_WARNING,
    UNSUPPORTED,
    Message,
)
from atmo_deploy.hil.link_faults import FaultyChannel
from atmo_deploy.hil.px4_modes import mode_from_command
from atmo_deploy.hil.px4_params import encode_param_value
from atmo_deploy.hil.telemetry import MSG_ESC_STATUS, TelemetryBuilder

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
MAVLINK2_MAGIC = bytes([mavlink2.PROTOCOL_MARKER_V2])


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
        self._telemetry = TelemetryBuilder(self._mav, self.stats)
        self._senders = dict(self._telemetry.builders)
        heartbeat = self._senders[mavlink2.MAVLINK_MSG_ID_HEARTBEAT]

        def heartbeat_and_bookkeeping(emulator: Emulator) -> mavlink2.MAVLink_message:
            self._forget_silent_clients(emulator)
            return heartbeat(emulator)

        self._senders[mavlink2.MAVLINK_MSG_ID_HEARTBEAT] = heartbeat_and_bookkeeping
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

    def _forget_silent_clients(self, emulator: Emulator) -> None:
        now = time.monotonic()
        for system in [s for s, seen in self._clients.items() if now - seen > CLIENT_TIMEOUT_S]:
            del self._clients[system]
            emulator.commander.events.append(("client", f"system {system} lost (no heartbeat)"))

    def _param_value(self, emulator: Emulator, name: str) -> mavlink2.MAVLink_message:
        params = emulator.params
        spec = params.spec(name)
        return self._mav.param_value_encode(
            name.encode("ascii"), encode_param_value(params[name], spec.param_type),
            spec.param_type, len(params), params.index_of(name))


def _finite(value: float) -> float:
    return value if math.isfinite(value) else -1.0
