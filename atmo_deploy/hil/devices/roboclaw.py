"""An emulated RoboClaw on a pseudo-terminal: ATMO's tilt motor controller for tests.

It speaks the packet-serial protocol as the RoboClaw manual gives it (address, command, data,
CRC16 over all of it; 0xFF acknowledges a valid write, an invalid packet gets no answer; a
packet whose bytes are more than 10 ms apart is discarded) for the commands the driver
(``atmo_deploy.runtime.tilt.roboclaw``) uses. Its M2 duty drives the emulated vehicle's tilt
through the vehicle's tilt-rate model (duty / full duty = the tilt-rate fraction, forward =
toward flight), and its M2 encoder reports the true tilt through the inverse of
``vehicle.tilt.encoder_map``. S5 in Home(User) mode is a switch at the drive end: it stops
backward (toward drive) duty and zeroes the encoder. The line speed the client sets on the pty
must equal the controller's baud, else it hears nothing (a wrong baud on a real UART).

Faults for tests: a corrupted byte in every Nth reply, and an encoder that stops counting from
a given vehicle time (a disconnected encoder).

The emulator core does not import this module: ``attach`` connects it through the emulator's
tilt-actuator hook.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import select
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from basicmicro.utils import initialize_crc_table

from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle.params import EncoderMap

if TYPE_CHECKING:
    from atmo_deploy.hil.emulator import Emulator

#: Bytes more than this apart (s) end a packet (RoboClaw manual, "Packet Timeout").
PACKET_TIMEOUT_S = 0.010
FULL_DUTY = 32767
#: ReadError bit of an active S5 input (warnings are the high 16 bits).
STATUS_S5_ACTIVE = 0x0080 << 16
HOME_USER = 0x62
#: The switch closes this close (rad) to the drive end of the travel.
SWITCH_BAND_RAD = math.radians(0.05)
VERSION = "USB Roboclaw 2x15a v4.2.8 (atmo-hil emulation)\n"
_CRC_TABLE = initialize_crc_table(0x1021)

#: Data bytes that follow [address, command] in the writes served (then the CRC).
WRITE_DATA = {14: 1, 20: 0, 23: 4, 33: 2, 53: 6, 74: 5}
#: Reads served: [address, command] and the reply is data + CRC.
READS = (15, 17, 21, 75, 90)


def crc16(data: bytes, crc: int = 0) -> int:
    """The RoboClaw CRC16 (CCITT polynomial 0x1021, initial 0) of ``data``."""
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[(crc >> 8) ^ byte]) & 0xFFFF
    return crc


@dataclass
class RoboClawFaults:
    """Faults to inject: ``corrupt_every`` N replies one byte is flipped (0 = never);
    ``encoder_stall_at_s``: vehicle time from which the encoder stops counting."""

    corrupt_every: int = 0
    encoder_stall_at_s: float | None = None


@dataclass
class _State:
    duty: int = 0
    serial_timeout_s: float = 0.0
    pins: bytes = bytes(5)
    encoder_offset: float = 0.0
    frozen_counts: int | None = None
    replies: int = 0
    corrupted: int = 0
    bad_packets: int = 0
    last_byte_s: float = field(default_factory=time.perf_counter)


class EmulatedRoboClaw:
    """The controller on a fresh pty; ``path`` is what the driver opens.

    Args:
        encoder: the vehicle's encoder map (counts <-> tilt).
        tilt_range_rad: the vehicle's tilt travel (min, max), for the drive-end switch.
        baud: the controller's configured baud rate.
        faults: faults to inject.
        homed: True starts with the encoder referenced (counts match the map); False starts
            at 0 counts wherever the arm is, as a controller just powered up.
        say: where the duty stop lines go (wall time of each stop, for the kill test).
    """

    def __init__(self, encoder: EncoderMap, tilt_range_rad: tuple[float, float],
                 baud: int = 115200, faults: RoboClawFaults | None = None, homed: bool = True,
                 say: Callable[[str], None] | None = None) -> None:
        self.encoder = encoder
        self.tilt_range_rad = tilt_range_rad
        self.baud = baud
        self.faults = faults or RoboClawFaults()
        self.say = say or (lambda line: print(line, flush=True))
        self.state = _State()
        self.tilt_rad = 0.0
        self.time_s = 0.0
        self._homed_at_start = homed
        self._lock = threading.Lock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)  # kept open: the master never sees a hang-up between clients
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="roboclaw", daemon=True)
        self._started = False

    # ---------------------------------------------------------------- emulator side
    def start(self, tilt_rad: float) -> None:
        """Power up with the arm at ``tilt_rad`` and serve the pty."""
        self.tilt_rad = tilt_rad
        if not self._homed_at_start:
            self.state.encoder_offset = self._raw_counts()
        self._started = True
        self._thread.start()

    def tilt_rate(self, time_s: float, tilt_rad: float) -> float:
        """Tilt-rate fraction in [-1, 1] (+ = toward drive) for the next physics step at
        vehicle time ``time_s`` with the arm at ``tilt_rad``: the M2 duty through the
        vehicle's tilt-rate model, stopped by the home switch and the serial timeout."""
        self.time_s, self.tilt_rad = time_s, tilt_rad
        with self._lock:
            state = self.state
            if (state.serial_timeout_s > 0 and state.duty != 0
                    and time.perf_counter() - state.last_byte_s > state.serial_timeout_s):
                self._set_duty(0, "serial timeout")
            if self._switch_active():
                state.encoder_offset = self._raw_counts()  # Home(User): count 0 at the switch
                if state.duty < 0:
                    self._set_duty(0, "home switch")
            return -state.duty / FULL_DUTY

    def close(self) -> None:
        """Stop serving and close the pty."""
        self._stop.set()
        if self._started:
            self._thread.join(1.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # ---------------------------------------------------------------- the device
    def _switch_active(self) -> bool:
        return (self.state.pins[2] == HOME_USER
                and self.tilt_rad >= self.tilt_range_rad[1] - SWITCH_BAND_RAD)

    def _raw_counts(self) -> float:
        return self.encoder.counts_at(self.tilt_rad)

    def counts(self) -> int:
        """The M2 encoder now (counts, signed 32 bit)."""
        state = self.state
        stall = self.faults.encoder_stall_at_s
        if stall is not None and self.time_s >= stall:
            if state.frozen_counts is None:
                state.frozen_counts = round(self._raw_counts() - state.encoder_offset)
            return state.frozen_counts
        return round(self._raw_counts() - state.encoder_offset)

    def _set_duty(self, duty: int, why: str) -> None:
        before = self.state.duty
        self.state.duty = duty
        if before != 0 and duty == 0:
            self.say(f"atmo-hil: roboclaw M2 stopped ({why}) at wall {time.perf_counter():.6f} s,"
                     f" vehicle {self.time_s:.3f} s")

    def _line_speed_ok(self) -> bool:
        speed = termios.tcgetattr(self._master)[4]
        return speed == getattr(termios, f"B{self.baud}", None)

    def _serve(self) -> None:
        packet = bytearray()
        last = 0.0
        while not self._stop.is_set():
            readable, _, _ = select.select([self._master], [], [], 0.05)
            if not readable:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                time.sleep(0.01)  # no client on the slave side yet
                continue
            now = time.perf_counter()
            with self._lock:
                self.state.last_byte_s = now
            if not self._line_speed_ok():
                continue  # framing garbage at the wrong baud: nothing the controller can parse
            if packet and now - last > PACKET_TIMEOUT_S:
                packet.clear()
            last = now
            for byte in data:
                packet.append(byte)
                if self._complete(packet):
                    packet.clear()

    def _complete(self, packet: bytearray) -> bool:
        """Act on ``packet`` if it is whole; True when it is consumed (done or discarded)."""
        if not 0x80 <= packet[0] <= 0x87:
            return True  # not a packet start: resynchronise on the next byte
        if len(packet) < 2:
            return False
        command = packet[1]
        if command in READS:
            with self._lock:
                data = self._read(command)
            self._reply(bytes(packet[:2]), data)
            return True
        if command not in WRITE_DATA:
            return True
        size = 2 + WRITE_DATA[command] + 2
        if len(packet) < size:
            return False
        body, check = bytes(packet[:-2]), struct.unpack(">H", packet[-2:])[0]
        if crc16(body) != check:
            self.state.bad_packets += 1
            return True  # no acknowledgement for an invalid packet (the manual)
        with self._lock:
            self._write(command, body[2:])
        self._send(b"\xff")
        return True

    def _write(self, command: int, data: bytes) -> None:
        state = self.state
        if command == 14:
            state.serial_timeout_s = data[0] / 10.0
        elif command == 20:
            state.encoder_offset = self._raw_counts()
        elif command == 23:
            state.encoder_offset = self._raw_counts() - struct.unpack(">i", data)[0]
        elif command in (33, 53):
            duty = struct.unpack(">h", data[:2])[0]
            if duty < 0 and self._switch_active():
                duty = 0
            self._set_duty(max(-FULL_DUTY, min(FULL_DUTY, duty)), "duty command")
        elif command == 74:
            state.pins = data

    def _read(self, command: int) -> bytes:
        state = self.state
        if command == 15:
            return bytes([round(state.serial_timeout_s * 10)])
        if command == 17:
            counts = self.counts()
            status = 0x02 if state.duty > 0 else 0x00  # bit 1: direction
            return struct.pack(">iB", counts, status)
        if command == 21:
            return VERSION.encode() + b"\x00"
        if command == 75:
            return state.pins
        status = STATUS_S5_ACTIVE if self._switch_active() else 0
        return struct.pack(">I", status)

    def _reply(self, request: bytes, data: bytes) -> None:
        self._send(data + struct.pack(">H", crc16(request + data)))

    def _send(self, reply: bytes) -> None:
        state = self.state
        state.replies += 1
        every = self.faults.corrupt_every
        if every and state.replies % every == 0:
            flipped = bytearray(reply)
            flipped[len(flipped) // 2] ^= 0x5A
            reply = bytes(flipped)
            state.corrupted += 1
        with contextlib.suppress(OSError):
            os.write(self._master, reply)


def describe(device: EmulatedRoboClaw) -> str:
    """One line for the console: where the driver connects."""
    faults = device.faults
    extra = []
    if faults.corrupt_every:
        extra.append(f"1 reply in {faults.corrupt_every} corrupted")
    if faults.encoder_stall_at_s is not None:
        extra.append(f"encoder stalls at {faults.encoder_stall_at_s:g} s")
    tail = f" ({', '.join(extra)})" if extra else ""
    return f"atmo-hil: tilt RoboClaw on {device.path} at {device.baud} baud{tail}"


def device_stats(device: EmulatedRoboClaw) -> str:
    """Counters for the stop line."""
    state = device.state
    return (f"roboclaw replies {state.replies}, corrupted {state.corrupted}, "
            f"bad packets {state.bad_packets}")



def add_device_arguments(serve: argparse.ArgumentParser) -> None:
    """The ``atmo-hil serve`` flags of the emulated tilt controller."""
    group = serve.add_argument_group("tilt device (an emulated RoboClaw on a pty, docs/hil.md)")
    group.add_argument("--tilt-device", choices=("roboclaw",),
                       help="drive the tilt from an emulated RoboClaw whose pty path is printed "
                            "(atmo-deploy fly --tilt roboclaw:PTY)")
    group.add_argument("--roboclaw-baud", type=int, default=115200,
                       help="the emulated controller's baud rate (default 115200)")
    group.add_argument("--roboclaw-corrupt-every", type=int, default=0, metavar="N",
                       help="flip one byte in every Nth reply (0 = never)")
    group.add_argument("--roboclaw-encoder-stall-at", type=float, metavar="S",
                       help="the encoder stops counting from this vehicle time (s)")
    group.add_argument("--roboclaw-unhomed", action="store_true",
                       help="power up at 0 counts wherever the arm is (needs homing)")


def attach_device(args: argparse.Namespace, emulator: Emulator) -> EmulatedRoboClaw | None:
    """Start the device ``args`` ask for and let it drive ``emulator``'s tilt; None if none.

    Raises:
        AtmoError: a device flag without ``--tilt-device`` or a bad value.
    """
    if args.tilt_device is None:
        if (args.roboclaw_corrupt_every or args.roboclaw_encoder_stall_at is not None
                or args.roboclaw_unhomed):
            raise AtmoError("--roboclaw-* flags need --tilt-device roboclaw")
        return None
    if getattr(termios, f"B{args.roboclaw_baud}", None) is None:
        raise AtmoError(f"--roboclaw-baud {args.roboclaw_baud} is not a serial line speed")
    if args.roboclaw_corrupt_every < 0:
        raise AtmoError("--roboclaw-corrupt-every must be >= 0")
    tilt = emulator.physics.vehicle.tilt
    device = EmulatedRoboClaw(tilt.encoder_map, (tilt.min_angle, tilt.max_angle),
                              baud=args.roboclaw_baud,
                              faults=RoboClawFaults(args.roboclaw_corrupt_every,
                                                    args.roboclaw_encoder_stall_at),
                              homed=not args.roboclaw_unhomed)
    device.start(emulator.physics.tilt_rad)
    emulator.tilt_actuator = device.tilt_rate
    print(describe(device), flush=True)
    return device


class KinematicArm:
    """The controller driving an arm without MuJoCo: the tilt integrates duty x rate limit
    over wall time, about every ``step_s``, clamped to the travel (a bench setup for driver
    tests and benchmarks; flights use the emulator's physics through :func:`attach_device`).

    Args:
        device: the controller (started by :meth:`start`).
        rate_limit_rad_s: tilt rate at full duty (rad/s).
        tilt_rad: the arm's angle at power-up (rad).
        step_s: integration step (s of wall time).
    """

    def __init__(self, device: EmulatedRoboClaw, rate_limit_rad_s: float, tilt_rad: float,
                 step_s: float = 0.005) -> None:
        self.device = device
        self.rate_limit_rad_s = rate_limit_rad_s
        self.angle_rad = tilt_rad
        self.step_s = step_s
        self.history: list[tuple[float, float]] = []
        """(wall s, tilt rad) after each step."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kinematic-arm", daemon=True)

    def start(self) -> None:
        """Power the controller up and start moving."""
        self.device.start(self.angle_rad)
        self._thread.start()

    def close(self) -> None:
        """Stop moving and close the controller."""
        self._stop.set()
        self._thread.join(1.0)
        self.device.close()

    def _run(self) -> None:
        low, high = self.device.tilt_range_rad
        start = last = time.perf_counter()
        rate = self.device.tilt_rate(0.0, self.angle_rad)
        while not self._stop.wait(self.step_s):
            now = time.perf_counter()
            step = min(now - last, 10 * self.step_s)  # wall time, so a late thread keeps pace
            self.angle_rad = min(max(self.angle_rad + rate * self.rate_limit_rad_s * step, low),
                                 high)
            # the controller sees the arm where this step left it, and the duty it returns
            # drives the next step (its encoder never lags the arm by a step)
            rate = self.device.tilt_rate(now - start, self.angle_rad)
            self.history.append((now, self.angle_rad))
            last = now
