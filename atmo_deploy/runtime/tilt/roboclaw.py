"""ATMO's tilt motor on a RoboClaw: the driver, its watchdog process, soft limits, stall
detection and limit-switch homing.

As on the paper's robot (shared/reference/atmo-robot.md section 9): packet serial over USB at
address 0x80 and 115200 baud, motor M2 open loop, duty int(127 |v|) capped at 126 of 127;
v < 0 drives M2 forward (toward flight, tilt falls), v > 0 backward (toward drive, tilt rises);
the M2 encoder gives the tilt through ``vehicle.tilt.encoder_map``; S5 is a Home(User) switch
at the drive end (0 counts, 90 deg). The protocol is spoken by Basicmicro's ``basicmicro``
package; this module adds what flying needs:

- one process owns the serial port (the *watchdog*, ``python -m`` this module). The runtime
  talks to it over a pipe; it sets duty 0 when no command came for ``watchdog_s`` (100 ms),
  when the pipe closes (the runtime exited, crashed or was SIGKILLed) and on SIGTERM. The
  controller's own serial timeout (``serial_timeout_s``) stops the motor if the watchdog dies
  too;
- soft limits: no duty into either end once the angle is within ``soft_limit_margin_deg`` of
  it, before the limit switch;
- stall: duty of at least ``stall_duty`` for ``stall_window_s`` without ``stall_counts`` of
  encoder motion latches a fault (duty 0) that the flight reports as its failsafe cause;
- blind: no valid encoder reading for ``stale_hold_s`` holds the arm (duty 0) until readings
  return; for ``link_down_s`` it latches a fault;
- corrupted bytes: every packet is CRC16-checked by basicmicro; a failed write is retried up
  to ``retries`` times, a failed encoder read at the next poll; each failure is reported as a
  link error, never as an angle.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from atmo_deploy.errors import AtmoError
from atmo_deploy.runtime.links import TiltFeedback
from atmo_deploy.runtime.sim import _die_with_parent
from atmo_deploy.runtime.tilt import TiltActuator
from atmo_deploy.vehicle.params import EncoderMap, Tilt

#: Baud rates a RoboClaw can be set to (packet serial).
ROBOCLAW_BAUDS = (2400, 9600, 19200, 38400, 57600, 115200, 230400, 460800)
#: Full-scale duty of the DutyM2 command (RoboClaw units).
FULL_DUTY = 32767
#: The paper's duty scale: a tilt rate v maps to int(127 |v|) of 127.
DUTY_STEPS = 127
#: SetPinFunctions modes as on the paper's robot: S3 default, S4 and S5 Home(User).
PIN_DEFAULT, PIN_HOME_USER = 0x00, 0x62
#: ReadError (command 90) bit of the S5 signal (the drive-end homing switch) being active.
STATUS_S5_ACTIVE = 0x0080 << 16


class RoboClawError(AtmoError):
    """The tilt controller cannot be used (port, baud, address, configuration); one line."""


@dataclass(frozen=True)
class RoboClawConfig:
    """How the tilt motor is driven and watched (times in s of wall time)."""

    port: str
    """serial device, e.g. ``/dev/ttyACM1`` (better a udev name such as ``/dev/atmo-tilt``)."""
    baud: int = 115200
    """packet-serial baud rate set on the controller."""
    address: int = 0x80
    """packet-serial address (0x80-0x87)."""
    max_duty: int = 126
    """duty cap in 1/127 of full duty (the paper's 126)."""
    watchdog_s: float = 0.1
    """duty 0 when no tilt command arrived for this long."""
    poll_period_s: float = 0.01
    """encoder read period (the duty is re-sent at the same period while it is not 0)."""
    reply_timeout_s: float = 0.02
    """wait for a reply byte before the packet counts as lost."""
    retries: int = 3
    """tries per packet before the controller counts as unreachable."""
    serial_timeout_s: float = 0.2
    """the controller's own serial timeout (100 ms steps): it stops both motors when no byte
    arrives for this long, e.g. if the watchdog process itself is killed."""
    soft_limit_margin_deg: float = 0.5
    """no duty into an end once within this angle (deg) of it."""
    stall_duty: int = 25
    """stall detection runs at duties of at least this (1/127 of full duty)."""
    stall_window_s: float = 0.2
    """a stall is this long at ``stall_duty`` or more with fewer than ``stall_counts``."""
    stall_counts: int = 10
    """encoder counts of motion that show the arm moves."""
    stale_hold_s: float = 0.1
    """no valid encoder reading for this long: duty 0 until readings return (not a fault)."""
    link_down_s: float = 0.5
    """no valid encoder reading for this long is a fault (the controller's own serial
    timeout stops the motor meanwhile if no packet reaches it)."""
    homing_duty: int = 40
    """duty (1/127) toward the drive-end switch while homing."""

    def validate(self) -> None:
        """Raise RoboClawError naming the first bad value."""
        if self.baud not in ROBOCLAW_BAUDS:
            raise RoboClawError(f"RoboClaw baud {self.baud} is not one the controller supports "
                                f"({', '.join(map(str, ROBOCLAW_BAUDS))})")
        if not 0x80 <= self.address <= 0x87:
            raise RoboClawError(f"RoboClaw address 0x{self.address:x} is outside 0x80-0x87")
        if not 1 <= self.max_duty <= DUTY_STEPS or not 1 <= self.homing_duty <= self.max_duty:
            raise RoboClawError("RoboClaw duties must lie in 1..127 (homing <= max)")
        if not 0.1 <= self.serial_timeout_s <= 25.5:
            raise RoboClawError("RoboClaw serial timeout must lie in [0.1, 25.5] s")


def parse_tilt_spec(spec: str) -> RoboClawConfig:
    """``roboclaw:PORT[:BAUD]`` -> the config (e.g. ``roboclaw:/dev/ttyACM1:115200``)."""
    kind, _, rest = spec.partition(":")
    if kind != "roboclaw" or not rest:
        raise RoboClawError(f"--tilt {spec!r}: expected roboclaw:PORT[:BAUD]")
    port, baud = rest, 115200
    head, _, tail = rest.rpartition(":")
    if head and tail.isdigit():
        port, baud = head, int(tail)
    config = RoboClawConfig(port=port, baud=baud)
    config.validate()
    return config


def duty_for_rate(rate: float, max_duty: int = 126) -> int:
    """DutyM2 value (RoboClaw units, +-32767) for a tilt-rate command ``rate`` in [-1, 1].

    The paper's mapping: int(127 |rate|) capped at ``max_duty`` of 127 steps; rate < 0 (toward
    flight) is forward (positive duty), rate > 0 (toward drive) backward.
    """
    steps = min(int(DUTY_STEPS * min(abs(rate), 1.0)), max_duty)
    return (1 if rate < 0 else -1) * (steps * FULL_DUTY // DUTY_STEPS)


@dataclass(frozen=True)
class SoftLimits:
    """Tilt angles (rad) beyond which no duty drives further into an end.

    A duty is refused once the arm would cross a limit within ``lookahead_s`` at the rate it
    asks for (rate limit ``rate_limit_rad_s`` x duty fraction): the stopping distance of one
    encoder poll plus the command's way to the motor, so a fast approach stops as close to the
    limit as a slow one.
    """

    flight_rad: float
    drive_rad: float
    rate_limit_rad_s: float
    lookahead_s: float = 0.03

    @staticmethod
    def of(tilt: Tilt, margin_deg: float) -> SoftLimits:
        """Inside the travel covered by both the vehicle's range and the encoder map."""
        angles = [math.radians(a) for a in tilt.encoder_map.angle_deg]
        margin = math.radians(margin_deg)
        return SoftLimits(flight_rad=max(tilt.min_angle, min(angles)) + margin,
                          drive_rad=min(tilt.max_angle, max(angles)) - margin,
                          rate_limit_rad_s=tilt.rate_limit)

    def allow(self, duty: int, angle_rad: float) -> bool:
        """Whether ``duty`` (forward > 0 = toward flight) may be applied at ``angle_rad``."""
        travel = abs(duty) / FULL_DUTY * self.rate_limit_rad_s * self.lookahead_s
        if duty > 0:
            return angle_rad - travel > self.flight_rad
        if duty < 0:
            return angle_rad + travel < self.drive_rad
        return True


# ------------------------------------------------------------------------ the serial side
def _open_controller(config: RoboClawConfig) -> Any:
    """basicmicro's ``Basicmicro`` on the port, with two corrections for flying:

    - basicmicro 2.0.10 waits up to 1 s for a reply (``timeout=1``); here
      ``reply_timeout_s``, so a lost reply costs milliseconds, not the watchdog's budget;
    - its write acknowledgement accepts any byte; the RoboClaw acknowledges with 0xFF and
      stays silent on a bad packet, so anything else (a corrupted byte, a stale reply) is a
      failed packet. Stale input is dropped before each packet.
    """
    from basicmicro import Basicmicro

    class Controller(Basicmicro):
        def Open(self) -> bool:  # noqa: N802 (basicmicro's name)
            if not super().Open():
                return False
            self._port.timeout = config.reply_timeout_s
            return True

        def _sendcommand(self, address: int, command: int) -> None:
            if self.is_connected:
                self._port.reset_input_buffer()
            super()._sendcommand(address, command)

        def _writechecksum(self) -> bool:
            self._writeword(self._crc & 0xFFFF)
            ok, value = self._readbyte()
            return bool(ok and value == 0xFF)

    logging.getLogger("basicmicro").setLevel(logging.CRITICAL)  # failures are reported here
    return Controller(config.port, config.baud, timeout=config.reply_timeout_s, retries=1)


class LinkDownError(Exception):
    """No valid answer after all retries."""


class _Watchdog:
    """The loop of the process that owns the port (see the module docstring)."""

    def __init__(self, config: RoboClawConfig, encoder: EncoderMap, limits: SoftLimits,
                 emit: Callable[[dict[str, Any]], None]) -> None:
        self.config = config
        self.encoder = encoder
        self.limits = limits
        self.emit = emit
        self.controller = _open_controller(config)
        self.rate = 0.0
        self.last_command_s: float | None = None
        self.applied_duty: int | None = None
        self.last_write_s = -math.inf
        self.fault: str | None = None
        self.homing_since: float | None = None
        self.watchdog_tripped = False
        self.limited = False
        self.blind = False
        self.counts: int | None = None
        self.angle_rad: float | None = None
        self.valid_read_s = time.perf_counter()
        self._stall_start: tuple[float, int, int] | None = None  # time, counts, sign
        self.link_errors = 0

    # ---- packets with retries
    def _call(self, what: str, function: Callable[..., Any], *args: Any,
              tries: int | None = None) -> Any:
        from basicmicro.exceptions import BasicmicroError
        from serial import SerialException

        tries = self.config.retries if tries is None else tries
        for attempt in range(1, tries + 1):
            try:
                result = function(self.config.address, *args)
            except (BasicmicroError, SerialException, OSError, ValueError) as error:
                cause = f"{type(error).__name__}: {error}"
            else:
                ok = result[0] if isinstance(result, tuple) else result
                if ok:
                    return result
                cause = "no valid reply"
            self.link_errors += 1
            self.emit({"link_error": f"{what}: {cause} (try {attempt} of {tries})",
                       "t": time.perf_counter()})
        raise LinkDownError(f"{what}: no valid answer after {tries} tries")

    def open(self) -> str:
        """Open the port, check the controller answers, configure it; returns its version."""
        config = self.config
        if not Path(config.port).exists():
            raise RoboClawError(f"RoboClaw port {config.port} does not exist (check the cable "
                                "and the udev rule)")
        if not self.controller.Open():
            raise RoboClawError(f"cannot open the RoboClaw port {config.port} (permissions? "
                                "the user needs the dialout group)")
        try:
            version = self._call("read version", self.controller.ReadVersion)[1].strip()
        except LinkDownError:
            raise RoboClawError(f"no RoboClaw answers on {config.port} at {config.baud} baud, "
                                f"address 0x{config.address:x} (check the baud rate and "
                                "packet-serial address set on the controller)") from None
        try:
            self._call("set duty 0", self.controller.DutyM2, 0)
            self.applied_duty = 0
            self._call("set serial timeout", self.controller.SetTimeout,
                       config.serial_timeout_s)
            self._call("set pin functions", self.controller.SetPinFunctions, PIN_DEFAULT,
                       PIN_HOME_USER, PIN_HOME_USER, 0, 0)
            self._read_encoder()
        except LinkDownError as error:
            raise RoboClawError(f"RoboClaw on {config.port} does not accept the setup "
                                f"({error})") from None
        return version

    # ---- the loop
    def command(self, message: dict[str, Any]) -> None:
        """A message from the runtime."""
        now = time.perf_counter()
        if "rate" in message:
            self.rate = max(-1.0, min(1.0, float(message["rate"])))
            self.last_command_s = now
            self.watchdog_tripped = False
        elif message.get("home"):
            self.homing_since = now
        elif message.get("zero"):
            self._call("reset encoders", self.controller.ResetEncoders)

    def poll(self) -> None:
        """Read the encoder (and the switch while homing), then apply the duty."""
        now = time.perf_counter()
        try:  # one try: a lost reading is retried by the next poll, 10 ms on, so that the loop
            self._read_encoder(tries=1)  # never blocks long before it sees the pipe close
        except LinkDownError as error:
            if now - self.valid_read_s > self.config.link_down_s and self.fault is None:
                self._latch(f"tilt controller link down: {error}")
        if self.homing_since is not None:
            self._home_step(now)
        self.apply(now)

    def apply(self, now: float) -> None:
        """Send the duty the rules allow now (at once when it changes)."""
        duty = self._allowed_duty(now)
        if duty != self.applied_duty or (duty != 0 and
                                         now - self.last_write_s >= self.config.poll_period_s):
            with contextlib.suppress(LinkDownError):
                self._call("set duty", self.controller.DutyM2, duty)
                self.applied_duty = duty
                self.last_write_s = now
        self._check_stall(now)

    def _allowed_duty(self, now: float) -> int:
        config = self.config
        if self.fault is not None:
            return 0
        if self.homing_since is not None:
            return duty_for_rate(config.homing_duty / DUTY_STEPS, config.max_duty)
        if self.last_command_s is None:
            return 0
        if now - self.last_command_s > config.watchdog_s:
            if not self.watchdog_tripped:
                self.watchdog_tripped = True
                self.emit({"watchdog": f"no tilt command for {config.watchdog_s * 1e3:.0f} ms:"
                                       " duty 0", "t": now})
            return 0
        if now - self.valid_read_s > config.stale_hold_s:
            if not self.blind:
                self.blind = True
                self.emit({"encoder_stale": f"no valid encoder reading for "
                                            f"{config.stale_hold_s * 1e3:.0f} ms: holding the arm",
                           "t": now})
            return 0
        self.blind = False
        duty = duty_for_rate(self.rate, config.max_duty)
        allowed = self.angle_rad is not None and self.limits.allow(duty, self.angle_rad)
        if duty != 0 and not allowed:
            if not self.limited:
                self.limited = True
                end = "flight" if duty > 0 else "drive"
                angle = math.degrees(self.angle_rad) if self.angle_rad is not None else math.nan
                self.emit({"soft_limit": f"tilt soft limit toward {end} at {angle:.1f} deg",
                           "t": now})
            return 0
        self.limited = False
        return duty

    def _read_encoder(self, tries: int | None = None) -> None:
        start = time.perf_counter()
        _, counts, _status = self._call("read encoder", self.controller.ReadEncM2, tries=tries)
        stamp = 0.5 * (start + time.perf_counter())
        self.counts = int(counts)
        self.angle_rad = self.encoder.angle_rad(self.counts)
        self.valid_read_s = stamp
        self.emit({"angle": self.angle_rad, "counts": self.counts, "t": stamp,
                   "duty": self.applied_duty or 0})

    def _home_step(self, now: float) -> None:
        _, status = self._call("read status", self.controller.ReadError)
        if status & STATUS_S5_ACTIVE:
            self.homing_since = None
            self._call("set duty 0", self.controller.DutyM2, 0)
            self.applied_duty = 0
            self._call("reset encoders", self.controller.ResetEncoders)
            self._read_encoder()
            self.emit({"homed": self.counts, "t": now})

    def _check_stall(self, now: float) -> None:
        config = self.config
        duty = self.applied_duty or 0
        steps = round(abs(duty) * DUTY_STEPS / FULL_DUTY)
        if steps < config.stall_duty or self.counts is None or self.fault is not None:
            self._stall_start = None
            return
        sign = 1 if duty > 0 else -1
        if self._stall_start is None or self._stall_start[2] != sign:
            self._stall_start = (now, self.counts, sign)
            return
        since, counts, _ = self._stall_start
        if now - since < config.stall_window_s:
            return
        if abs(self.counts - counts) < config.stall_counts:
            self._latch(f"tilt encoder stalled: {abs(self.counts - counts)} counts in "
                        f"{(now - since) * 1e3:.0f} ms at duty {steps}/127 (arm blocked or "
                        "encoder disconnected)")
        else:
            self._stall_start = (now, self.counts, sign)

    def _latch(self, cause: str) -> None:
        self.fault = cause
        self.homing_since = None
        self.emit({"fault": cause, "t": time.perf_counter()})

    def stop(self) -> None:
        """Duty 0 (best effort, every retry) and close the port."""
        with contextlib.suppress(LinkDownError):
            self._call("set duty 0", self.controller.DutyM2, 0)
        self.controller.close()


class _CommandPipe:
    """The runtime's JSON lines on the watchdog's stdin."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.pending = b""

    def take(self, watchdog: _Watchdog, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (s) for commands and hand each to ``watchdog``, then apply
        the duty; False when the pipe closed."""
        readable, _, _ = select.select([self.fd], [], [], timeout_s)
        if not readable:
            return True
        data = os.read(self.fd, 65536)
        if not data:
            return False
        *lines, self.pending = (self.pending + data).split(b"\n")
        for line in lines:
            watchdog.command(json.loads(line))
        watchdog.apply(time.perf_counter())
        return True


def _serve(arguments: dict[str, Any]) -> int:
    """The watchdog process: JSON lines in on stdin, out on stdout."""
    config = RoboClawConfig(**arguments["config"])
    encoder = EncoderMap(tuple(arguments["encoder"]["counts"]),
                         tuple(arguments["encoder"]["angle_deg"]))
    limits = SoftLimits(**arguments["limits"])
    parent = os.getppid()
    out = sys.stdout
    stopping: list[int] = []

    def emit(message: dict[str, Any]) -> None:
        try:
            out.write(json.dumps(message) + "\n")
            out.flush()
        except (BrokenPipeError, OSError, ValueError):
            stopping.append(0)  # the runtime is gone: stop the arm

    signal.signal(signal.SIGTERM, lambda signum, _frame: stopping.append(signum))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runtime decides when the tilt stops
    watchdog = _Watchdog(config, encoder, limits, emit)
    try:
        emit({"ready": watchdog.open(), "t": time.perf_counter()})
    except RoboClawError as error:
        emit({"error": str(error)})
        watchdog.controller.close()
        return 2
    commands = _CommandPipe(sys.stdin.fileno())
    next_poll = time.perf_counter()
    try:
        while not stopping and os.getppid() == parent:
            if not commands.take(watchdog, max(0.0, next_poll - time.perf_counter())):
                break  # the runtime is gone (exit, crash, SIGKILL): stop the arm
            if time.perf_counter() >= next_poll:
                # what the pipe already holds first: a stall of this process (a loaded
                # machine) must not look like a silent runtime to the watchdog
                if not commands.take(watchdog, 0.0):
                    break
                watchdog.poll()
                next_poll = max(next_poll + config.poll_period_s, time.perf_counter())
    finally:
        watchdog.stop()
        emit({"stopped": True, "t": time.perf_counter()})
    return 0


# ------------------------------------------------------------------------ the runtime side
@dataclass
class TiltEvent:
    """Something the tilt controller reported: ``kind`` (link_error, watchdog, soft_limit,
    fault, homed, encoder_stale), text, wall time ``time_s`` (``time.perf_counter``)."""

    kind: str
    text: str
    time_s: float


@dataclass(frozen=True)
class EncoderReading:
    """One valid encoder reading: ``angle_rad``, raw ``counts``, wall time ``time_s``
    (``time.perf_counter``, middle of the request), duty applied then (RoboClaw units)."""

    angle_rad: float
    counts: int
    time_s: float
    duty: int


class RoboClawTilt:
    """The runtime's handle on the tilt motor: starts the watchdog process and talks to it.

    Args:
        config: port, baud and the safety figures.
        tilt: the vehicle's tilt section (encoder map, travel for the soft limits).
    """

    def __init__(self, config: RoboClawConfig, tilt: Tilt) -> None:
        config.validate()
        self.config = config
        self.limits = SoftLimits.of(tilt, config.soft_limit_margin_deg)
        self._encoder = tilt.encoder_map
        self._process: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()
        self._reading: EncoderReading | None = None
        self._events: list[TiltEvent] = []
        self._fault: str | None = None
        self._ready = threading.Event()
        self._homed = threading.Event()
        self._start_error: str | None = None
        self.version = ""
        self.link_errors = 0

    # ---- lifecycle
    def start(self, timeout_s: float = 5.0) -> str:
        """Start the watchdog and wait until the controller answered; returns its version.

        Raises:
            RoboClawError: missing port, no answer (wrong baud or address), refused setup.
        """
        if not Path(self.config.port).exists():
            raise RoboClawError(f"RoboClaw port {self.config.port} does not exist (check the "
                                "cable and the udev rule)")
        arguments = {"config": asdict(self.config),
                     "encoder": {"counts": list(self._encoder.counts),
                                 "angle_deg": list(self._encoder.angle_deg)},
                     "limits": asdict(self.limits)}
        self._process = subprocess.Popen(
            [sys.executable, "-m", __name__, json.dumps(arguments)], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, start_new_session=True, preexec_fn=_die_with_parent)
        threading.Thread(target=self._read_events, name="roboclaw-events", daemon=True).start()
        if not self._ready.wait(timeout_s) or self._start_error is not None:
            error = self._start_error or f"the RoboClaw watchdog did not start in {timeout_s} s"
            self.close()
            raise RoboClawError(error)
        return self.version

    def close(self) -> None:
        """Duty 0 and stop the watchdog (idempotent)."""
        process = self._process
        if process is None:
            return
        self._process = None
        with contextlib.suppress(OSError):
            process.stdin.close()  # the watchdog sees the pipe close: duty 0, port closed
        try:
            process.wait(2.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()

    # ---- commands
    def send_rate(self, rate: float) -> None:
        """Tilt-rate command, a fraction of the rate limit in [-1, 1] (+ = toward drive)."""
        self._send({"rate": float(rate)})

    def home(self, timeout_s: float = 15.0) -> None:
        """Drive toward the drive-end switch until it triggers (encoder zeroed there = 90 deg).

        Raises:
            RoboClawError: no switch within ``timeout_s``, or a fault meanwhile.
        """
        self._homed.clear()
        self._send({"home": True})
        deadline = time.perf_counter() + timeout_s
        while not self._homed.wait(0.05):
            if self._fault is not None or time.perf_counter() > deadline:
                self.close()
                raise RoboClawError(f"tilt homing failed: {self._fault or 'no home switch'} "
                                    f"within {timeout_s:.0f} s")

    def _send(self, message: dict[str, Any]) -> None:
        process = self._process
        if process is None or process.stdin is None:
            return
        try:
            process.stdin.write(json.dumps(message).encode() + b"\n")
            process.stdin.flush()
        except (BrokenPipeError, OSError):
            self._set_fault("the RoboClaw watchdog process exited")

    # ---- readings
    def reading(self) -> EncoderReading | None:
        """The latest valid encoder reading, or None before the first."""
        return self._reading

    def fault(self) -> str | None:
        """A latched fault (stall, link down, watchdog gone), or None."""
        return self._fault

    def drain_events(self) -> list[TiltEvent]:
        """What the controller reported since the last call."""
        with self._lock:
            events, self._events = self._events, []
        return events

    def _set_fault(self, cause: str) -> None:
        if self._fault is None:
            self._fault = cause
            with self._lock:
                self._events.append(TiltEvent("fault", cause, time.perf_counter()))

    def _read_events(self) -> None:
        process = self._process
        assert process is not None and process.stdout is not None
        for line in process.stdout:
            self._handle(json.loads(line))
        if not self._ready.is_set():
            self._start_error = self._start_error or "the RoboClaw watchdog exited at start"
            self._ready.set()
        elif self._process is not None:
            self._set_fault("the RoboClaw watchdog process exited")

    def _handle(self, message: dict[str, Any]) -> None:
        if "angle" in message:
            self._reading = EncoderReading(message["angle"], message["counts"], message["t"],
                                           message["duty"])
        elif "ready" in message:
            self.version = message["ready"]
            self._ready.set()
        elif "error" in message:
            self._start_error = message["error"]
            self._ready.set()
        elif "homed" in message:
            self._homed.set()
            self._add("homed", f"homed: encoder {message['homed']} counts at the switch",
                      message["t"])
        elif "fault" in message:
            self._fault = self._fault or message["fault"]
            self._add("fault", message["fault"], message["t"])
        else:
            for kind in ("link_error", "watchdog", "soft_limit", "encoder_stale"):
                if kind in message:
                    self.link_errors += kind == "link_error"
                    self._add(kind, message[kind], message["t"])

    def _add(self, kind: str, text: str, time_s: float) -> None:
        with self._lock:
            self._events.append(TiltEvent(kind, text, time_s))


if __name__ == "__main__":
    sys.exit(_serve(json.loads(sys.argv[1])))


class RoboClawActuator(TiltActuator):
    """:class:`TiltActuator` on the RoboClaw driver.

    Readings are stamped on the wall clock where they were measured; :meth:`bind_clock` gives
    the vehicle clock that turns them into vehicle time (``TiltFeedback.time_us``, 0 before).
    What the controller reports (link errors, watchdog trips, soft limits) goes to ``on_event``.

    Args:
        driver: a started :class:`RoboClawTilt`.
        on_event: called with each :class:`TiltEvent` from the flight's thread.
    """

    def __init__(self, driver: RoboClawTilt,
                 on_event: Callable[[TiltEvent], None] | None = None) -> None:
        self.driver = driver
        self.on_event = on_event
        self._clock: Callable[[float], float] | None = None
        self._reading: EncoderReading | None = None
        self._feedback: TiltFeedback | None = None
        self.counts: dict[str, int] = {}
        """How many events of each kind the controller reported."""

    def bind_clock(self, vehicle_time_s: Callable[[float], float]) -> None:
        """Wall time (``time.perf_counter``) -> vehicle time (s), for the readings' stamps."""
        self._clock = vehicle_time_s

    def send_tilt_rate(self, rate: float, time_us: int) -> None:
        self.driver.send_rate(rate)

    def tilt_angle(self) -> TiltFeedback | None:
        self._dispatch()
        reading = self.driver.reading()
        if reading is not None and reading is not self._reading:
            self._reading = reading
            vehicle_s = self._clock(reading.time_s) if self._clock is not None else 0.0
            self._feedback = TiltFeedback(time_us=round(vehicle_s * 1e6),
                                          angle_rad=reading.angle_rad, received_s=reading.time_s,
                                          vehicle_stamped=False)
        return self._feedback

    def fault(self) -> str | None:
        return self.driver.fault()

    def close(self) -> None:
        self.driver.close()
        self._dispatch()

    def _dispatch(self) -> None:
        for event in self.driver.drain_events():
            self.counts[event.kind] = self.counts.get(event.kind, 0) + 1
            if self.on_event is not None:
                self.on_event(event)
