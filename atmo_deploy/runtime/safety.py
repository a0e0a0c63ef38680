"""Safety monitors of the flight: pre-arm checks and the in-flight failsafe triggers.

Every monitor returns None when all is well, or a one-line cause. The cause becomes the
report's ``failsafe`` field and a ``failsafe`` event in the flight log. Times are vehicle time
(s) from :class:`atmo_deploy.runtime.telemetry.VehicleClock`.
"""

from __future__ import annotations

import math
import signal
from dataclasses import dataclass
from types import FrameType

import numpy as np

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.runtime.telemetry import Telemetry


@dataclass(frozen=True)
class SafetyLimits:
    """Failsafe thresholds (the training envelope of the paper and the released code).

    Attributes:
        stale_estimate_s: longest time without an ODOMETRY arriving (vehicle s).
        heartbeat_timeout_s: longest gap between the vehicle's HEARTBEATs (wall s; MAVSDK's
            connection timeout).
        max_distance_xy_m: largest horizontal distance from the goal (m).
        max_speed_m_s: largest speed (m/s).
        max_height_m: largest height above the ground (m, ENU z).
        min_odometry_rate_hz: lowest ODOMETRY rate accepted before arming (Hz, vehicle time).
        max_ground_speed_m_s: largest speed accepted on the ground before arming (m/s).
        max_ground_height_m: largest |height| accepted on the ground before arming (m).
        rc_handover_channel: the pilot's hand-over (offboard) switch, 1-based RC channel
            (ATMO: channel 9, index 8 in atmo-robot.md section 9).
        rc_switch_on_us: PWM at or above which the switch is on (ATMO: 1934 on, 1094 off).
    """

    stale_estimate_s: float = 0.100
    heartbeat_timeout_s: float = 3.0
    max_distance_xy_m: float = 1.5
    max_speed_m_s: float = 2.0
    max_height_m: float = 3.0
    min_odometry_rate_hz: float = 45.0
    rc_handover_channel: int = 9
    rc_switch_on_us: int = 1700
    max_ground_speed_m_s: float = 0.3
    max_ground_height_m: float = 0.5


def check_estimate_values(state: VehicleState, limits: SafetyLimits) -> str | None:
    """Pre-arm: the estimate is finite and says the vehicle stands still on the ground."""
    values = np.concatenate([state.position_enu, state.quat_enu_flu, state.velocity_enu,
                             state.rates_flu, [state.tilt_rad]])
    if not np.all(np.isfinite(values)):
        return "the state estimate contains NaN or inf"
    if abs(state.position_enu[2]) > limits.max_ground_height_m:
        return (f"the estimate puts the vehicle {state.position_enu[2]:.2f} m above the ground "
                "before take-off")
    speed = float(np.linalg.norm(state.velocity_enu))
    if speed > limits.max_ground_speed_m_s:
        return f"the estimate says the vehicle moves at {speed:.2f} m/s before take-off"
    return None


def check_telemetry(telemetry: Telemetry, limits: SafetyLimits,
                    tilt_range_rad: tuple[float, float]) -> str | None:
    """Pre-arm: ODOMETRY rate, sane values, tilt feedback present and in range, the goal
    inside the envelope around the vehicle."""
    rate = telemetry.odometry_rate_hz()
    if rate < limits.min_odometry_rate_hz:
        return (f"ODOMETRY arrives at {rate:.1f} Hz of vehicle time, the policy needs >= "
                f"{limits.min_odometry_rate_hz:.0f} Hz")
    if telemetry.tilt is None:
        return "no tilt-angle feedback from the vehicle"
    low, high = tilt_range_rad
    tilt = telemetry.tilt.angle_rad
    if not (np.isfinite(tilt) and low - 0.05 <= tilt <= high + 0.05):
        return f"tilt feedback {tilt:.3f} rad is outside [{low:.2f}, {high:.2f}] rad"
    state = telemetry.state()
    assert state is not None  # odometry and tilt are present
    cause = check_estimate_values(state, limits)
    if cause is not None:
        return cause
    distance = float(np.linalg.norm(state.goal_enu[:2] - state.position_enu[:2]))
    if distance > limits.max_distance_xy_m:
        return (f"the goal is {distance:.2f} m from the vehicle, outside the policy's "
                f"{limits.max_distance_xy_m} m envelope")
    return None


def odometry_silence_s(telemetry: Telemetry, wall_s: float) -> float:
    """Vehicle time since the last ODOMETRY arrived (s): the wall time since its reception
    at the vehicle clock's rate. Unlike "now - stamp" it does not grow with a constant
    transport latency, nor with the offset error of the clock estimate."""
    odo = telemetry.odometry
    if odo is None:
        return math.inf
    return telemetry.clock.rate * max(0.0, wall_s - odo.received_s)


def check_stale(telemetry: Telemetry, limits: SafetyLimits, wall_s: float) -> str | None:
    """In flight: no ODOMETRY arrived for ``stale_estimate_s`` of vehicle time."""
    if telemetry.odometry is None:
        return "no state estimate"
    silence = odometry_silence_s(telemetry, wall_s)
    if silence > limits.stale_estimate_s:
        return f"stale estimate: no ODOMETRY for {silence * 1e3:.0f} ms"
    return None


def check_heartbeat(telemetry: Telemetry, limits: SafetyLimits, wall_s: float) -> str | None:
    """The vehicle's HEARTBEAT stopped for longer than ``heartbeat_timeout_s`` (wall s)."""
    last = telemetry.status.heartbeat_s
    if last is not None and wall_s - last > limits.heartbeat_timeout_s:
        return f"vehicle heartbeat lost for {wall_s - last:.1f} s"
    return None


def check_rc_handover(telemetry: Telemetry, limits: SafetyLimits) -> str | None:
    """The pilot's hand-over switch is off. No RC_CHANNELS at all (the emulator, a vehicle
    without RC telemetry) leaves the decision to the flight controller."""
    rc = telemetry.rc
    index = limits.rc_handover_channel - 1
    if rc is None or index >= len(rc.pwm_us) or rc.pwm_us[index] == 0:
        return None
    if rc.pwm_us[index] < limits.rc_switch_on_us:
        return (f"RC hand-over switch (channel {limits.rc_handover_channel}) is off "
                f"({rc.pwm_us[index]} us)")
    return None


def check_envelope(state: VehicleState, limits: SafetyLimits) -> str | None:
    """In offboard: the state is inside the training envelope."""
    values = np.concatenate([state.position_enu, state.velocity_enu, state.quat_enu_flu])
    if not np.all(np.isfinite(values)):
        return "envelope: the state estimate contains NaN or inf"
    distance = float(np.linalg.norm(state.position_enu[:2] - state.goal_enu[:2]))
    if distance > limits.max_distance_xy_m:
        return f"envelope: {distance:.2f} m from the goal (limit {limits.max_distance_xy_m} m)"
    speed = float(np.linalg.norm(state.velocity_enu))
    if speed > limits.max_speed_m_s:
        return f"envelope: speed {speed:.2f} m/s (limit {limits.max_speed_m_s} m/s)"
    if state.position_enu[2] > limits.max_height_m:
        return (f"envelope: height {state.position_enu[2]:.2f} m "
                f"(limit {limits.max_height_m} m)")
    return None


def check_command(command: Command) -> str | None:
    """The controller's output is finite and within range (never clipped into validity)."""
    if command.is_valid():
        return None
    motors = np.asarray(command.motors, dtype=float)
    return (f"bad controller output: motors {np.array2string(motors, precision=3)}, "
            f"tilt rate {command.tilt_rate:.3f}")


class SignalMonitor:
    """Turns SIGINT and SIGTERM into a failsafe cause instead of killing the process.

    Use as a context manager; the previous handlers come back on exit.
    """

    def __init__(self) -> None:
        self.received: str | None = None
        self.count = 0
        self._previous: dict[int, object] = {}

    def __enter__(self) -> SignalMonitor:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        self.received = signal.Signals(signum).name

    def check(self) -> str | None:
        """The failsafe cause once a signal arrived."""
        return None if self.received is None else f"{self.received} received"
