"""PX4-like commander: arming, flight modes, take-off, landing, land detector and the
offboard-loss failsafe. It decides every physics step what the motors and the tilt get.

Positions and velocities are world ENU (m, m/s); times are vehicle time (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from atmo_deploy.hil.position_controller import PositionController, PositionSetpoint, yaw_of
from atmo_deploy.px4.modes import FlightMode, LandedState
from atmo_deploy.px4.params import ParamStore

if TYPE_CHECKING:  # annotations only: the EKF (filterpy, ~1 s to import) loads with the emulator
    from atmo_deploy.hil.ekf import Estimate

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
# MAV_SEVERITY
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_INFO = 6

#: Geodetic origin of the local frame (Caltech CAST arena): HOME_POSITION, NAV_TAKEOFF param7.
ORIGIN_LAT_DEG = 34.1374
ORIGIN_LON_DEG = -118.1257
ORIGIN_ALTITUDE_AMSL = 230.0
#: Motor command while armed on the ground (PX4 spins the motors at idle when armed).
IDLE_COMMAND = 0.05
#: Period (s) of the autopilot's position and attitude controller (100 Hz; PX4 runs its position
#: control at 50 Hz): commands are held over the physics steps in between.
CONTROL_PERIOD_S = 0.01
#: Largest gap (s) between two actuator setpoints that still counts as a stream (2 Hz).
STREAM_MAX_GAP_S = 0.5
#: How long (s) the stream must have been present before Offboard may engage.
STREAM_QUALIFY_S = 1.0
LAND_DETECT_SPEED = 0.15
LAND_DETECT_THRUST = 0.6
LAND_DETECT_TIME_S = 0.5
TAKEOFF_DONE_M = 0.05
TAKEOFF_LEAD_M = 0.15
#: Fraction of the hover command above which a spooling-up vehicle counts as light on the ground.
LIGHT_ON_GROUND = 0.9
#: Acceleration limit (m/s^2) of the take-off setpoint (trapezoidal velocity profile).
SETPOINT_ACCELERATION = 1.0


@dataclass
class Message:
    """A STATUSTEXT to send: MAV_SEVERITY and text (at most 50 characters)."""

    severity: int
    text: str


class Commander:
    """Mode and arming state machine of the emulated autopilot.

    Args:
        params: the PX4 parameters (read every step, so PARAM_SET takes effect at once).
        controller: the position controller that flies the autopilot's own modes.
        home_altitude_amsl: altitude (m AMSL) of the local origin, for NAV_TAKEOFF's param7.
    """

    def __init__(self, params: ParamStore, controller: PositionController,
                 home_altitude_amsl: float) -> None:
        self.params = params
        self.controller = controller
        self.home_altitude_amsl = home_altitude_amsl
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed = True
        self.failsafe = False
        self.home_enu: np.ndarray | None = None
        self.home_changed = False
        self.messages: list[Message] = []
        self.events: list[tuple[str, str]] = []
        self._setpoint: PositionSetpoint | None = None
        self._takeoff_height = 0.0
        self._lifting = False
        self._stream_start = -math.inf
        self._stream_last = -math.inf
        self.offboard_controls = np.zeros(5)
        self.offboard_stamp_us = 0
        self._land_timer = 0.0
        self._air_timer = 0.0
        self._disarm_at: float | None = None
        self._last_commands = np.zeros(4)
        self._next_control_s = 0.0

    # ----------------------------------------------------------------- requests (MAVLink)
    def arm(self, now_s: float, estimate: Estimate | None, force: bool) -> int:
        """ARM_DISARM(1): returns a MAV_RESULT."""
        if self.armed:
            return ACCEPTED
        if not force and (estimate is None or not estimate.ready):
            return self._deny("Arming denied: estimate not ready")
        if self.mode is FlightMode.OFFBOARD and not self.stream_present(now_s):
            return self._deny("Arming denied: no offboard setpoint stream")
        if self.mode is FlightMode.LAND:
            return self._deny("Arming denied: in Land mode")
        self.armed = True
        self.landed = True
        self.failsafe = False
        self._disarm_at = None
        if estimate is not None:
            self.home_enu = estimate.position_enu.copy()
            self.home_changed = True
        self.controller.reset_integrators()
        self._enter(self.mode, now_s, estimate)
        self._event("armed", self.mode.label)
        return ACCEPTED

    def disarm(self, force: bool) -> int:
        """ARM_DISARM(0): returns a MAV_RESULT."""
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return self._deny("Disarming denied: not landed")
        self._disarm("Disarmed")
        return ACCEPTED

    def set_mode(self, mode: FlightMode, now_s: float, estimate: Estimate | None) -> int:
        """DO_SET_MODE: returns a MAV_RESULT."""
        if mode is FlightMode.OFFBOARD and not self.stream_present(now_s):
            return self._deny("Offboard: no setpoint stream for 1 s")
        self._enter(mode, now_s, estimate)
        return ACCEPTED

    def takeoff(self, altitude_amsl: float, now_s: float, estimate: Estimate | None) -> int:
        """NAV_TAKEOFF (param7 altitude AMSL, NaN = MIS_TAKEOFF_ALT above home)."""
        if math.isfinite(altitude_amsl):
            height = altitude_amsl - self.home_altitude_amsl - self._home_height()
        else:
            height = self.params["MIS_TAKEOFF_ALT"]
        if height <= 0.0:
            return self._deny("Takeoff denied: altitude below home")
        self._takeoff_height = height
        self._enter(FlightMode.TAKEOFF, now_s, estimate)
        return ACCEPTED

    def land(self, now_s: float, estimate: Estimate | None) -> int:
        """NAV_LAND: returns a MAV_RESULT."""
        self._enter(FlightMode.LAND, now_s, estimate)
        return ACCEPTED

    def actuator_target(self, controls: np.ndarray, stamp_us: int, now_s: float) -> None:
        """A SET_ACTUATOR_CONTROL_TARGET (group 0) arrived: 4 motors in [0, 1], tilt rate."""
        self.offboard_alive(now_s)
        self.offboard_motors(np.asarray(controls[:4], float), stamp_us)
        self.offboard_tilt(float(controls[4]))

    def offboard_alive(self, stream_time_s: float) -> None:
        """The offboard stream's keep-alive (MAVLink: the setpoint itself; DDS:
        OffboardControlMode) stamped ``stream_time_s`` (vehicle s)."""
        if stream_time_s - self._stream_last > STREAM_MAX_GAP_S:
            self._stream_start = stream_time_s
        self._stream_last = max(self._stream_last, stream_time_s)

    def offboard_motors(self, motors: np.ndarray, stamp_us: int) -> None:
        """Direct motor setpoints (PX4 order, [0, 1]; NaN = stop). They hold until the next:
        PX4 keeps the last value when only the motor stream stops."""
        self.offboard_controls[0:4] = np.nan_to_num(np.asarray(motors[:4], float))
        self.offboard_stamp_us = stamp_us

    def offboard_tilt(self, rate: float) -> None:
        """The tilt-rate setpoint in [-1, 1] (NaN = stop)."""
        self.offboard_controls[4] = float(np.nan_to_num(rate))

    def stream_present(self, now_s: float) -> bool:
        """The actuator setpoint stream is alive and has been for more than 1 s."""
        return (now_s - self._stream_last <= STREAM_MAX_GAP_S
                and now_s - self._stream_start > STREAM_QUALIFY_S)

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if not self.armed or self.landed:
            return LandedState.ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode is FlightMode.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    # ----------------------------------------------------------------- every physics step
    def update(self, now_s: float, dt: float, estimate: Estimate | None,
               on_ground: bool) -> tuple[np.ndarray, float]:
        """Run the state machine for one step; returns motor commands (PX4 order, [0, 1])
        and the tilt-rate command ([-1, 1]) to apply for the next ``dt`` seconds."""
        if self.mode is FlightMode.OFFBOARD and \
                now_s - self._stream_last > self.params["COM_OF_LOSS_T"]:
            self._offboard_lost(now_s, estimate)
        if not self.armed:
            self._last_commands = np.zeros(4)
            return self._last_commands, 0.0
        self._detect_landing(now_s, dt, estimate, on_ground)
        if not self.armed:
            self._last_commands = np.zeros(4)
            return self._last_commands, 0.0
        if self.mode is FlightMode.OFFBOARD:
            self._last_commands = np.clip(self.offboard_controls[0:4], 0.0, 1.0)
            return self._last_commands, float(np.clip(self.offboard_controls[4], -1.0, 1.0))
        self._last_commands = self._autopilot(now_s, dt, estimate)
        return self._last_commands, 0.0

    def _autopilot(self, now_s: float, dt: float, estimate: Estimate | None) -> np.ndarray:
        if estimate is None or self._setpoint is None:
            return np.full(4, IDLE_COMMAND)
        if now_s < self._next_control_s - 1e-9:
            return self._last_commands
        dt = max(dt, CONTROL_PERIOD_S)
        self._next_control_s = now_s + CONTROL_PERIOD_S
        if self.mode is FlightMode.TAKEOFF:
            self._advance_takeoff(dt, estimate)
        elif self.mode is FlightMode.LAND:
            self._advance_landing(dt)
        if self.landed and self.mode is not FlightMode.TAKEOFF:
            self.controller.reset_integrators()
            return np.full(4, IDLE_COMMAND)
        # spooling up for take-off: the attitude integrator runs once the vehicle is light on
        # the ground (so an unbalanced airframe does not tip, and nothing winds up against the
        # ground before)
        spooling_up = self.landed and self.mode is FlightMode.TAKEOFF
        light = float(np.mean(self._last_commands)) >= LIGHT_ON_GROUND * \
            self.controller.hover_command
        return self.controller.compute(
            estimate, self._setpoint, dt, integrate_position=not self.landed,
            integrate_attitude=not self.landed or (spooling_up and light),
            max_speed_xy=self.params["MPC_XY_VEL_MAX"])

    def _advance_takeoff(self, dt: float, estimate: Estimate) -> None:
        target = self._home_height() + self._takeoff_height
        sp = self._setpoint
        z = float(sp.position_enu[2])
        previous = float(sp.velocity_enu[2])
        if self._lifting and not self.landed:  # just lifted off: the ramp starts from here
            z = float(estimate.position_enu[2])
            previous = min(max(float(estimate.velocity_enu[2]), 0.0),
                           self.params["MPC_TKO_SPEED"])
        self._lifting = self.landed
        speed = min(self.params["MPC_TKO_SPEED"], previous + SETPOINT_ACCELERATION * dt,
                    math.sqrt(2.0 * SETPOINT_ACCELERATION * max(target - z, 0.0)))
        z = min(target, z + speed * dt)
        if self.landed:  # spooling up: a setpoint just above the vehicle lifts it off
            z = min(target, float(estimate.position_enu[2]) + TAKEOFF_LEAD_M)
            speed = 0.0
        self._setpoint = PositionSetpoint(np.array([*sp.position_enu[0:2], z]),
                                          np.array([0.0, 0.0, speed]), sp.yaw_rad,
                                          np.array([0.0, 0.0, float(np.clip(
                                              (speed - previous) / dt, -SETPOINT_ACCELERATION,
                                              SETPOINT_ACCELERATION))]))
        if z >= target and abs(float(estimate.position_enu[2]) - target) < TAKEOFF_DONE_M:
            self.mode = FlightMode.HOLD
            self._setpoint = PositionSetpoint(self._setpoint.position_enu, np.zeros(3),
                                              sp.yaw_rad)
            self._event("mode", "AUTO.LOITER (takeoff complete)")

    def _advance_landing(self, dt: float) -> None:
        speed = self.params["MPC_LAND_SPEED"]
        sp = self._setpoint
        floor = self._home_height() - 1.0
        z = max(floor, float(sp.position_enu[2]) - speed * dt)
        self._setpoint = PositionSetpoint(np.array([*sp.position_enu[0:2], z]),
                                          np.array([0.0, 0.0, -speed]), sp.yaw_rad)

    def _detect_landing(self, now_s: float, dt: float, estimate: Estimate | None,
                        on_ground: bool) -> None:
        if estimate is None:
            return
        slow = abs(float(estimate.velocity_enu[2])) < LAND_DETECT_SPEED
        low_thrust = float(np.mean(self._last_commands)) < \
            LAND_DETECT_THRUST * self.controller.hover_command
        if self.landed:
            if self._disarm_at is not None and now_s >= self._disarm_at:
                self._disarm("Disarmed after landing")
                return
            self._air_timer = self._air_timer + dt if not on_ground else 0.0
            if self._air_timer > 0.2:
                self.landed = False
                self._disarm_at = None
                self._event("takeoff", "airborne")
            return
        grounded = on_ground and slow and low_thrust
        self._land_timer = self._land_timer + dt if grounded else 0.0
        if self._land_timer >= LAND_DETECT_TIME_S:
            self.landed = True
            self._land_timer = 0.0
            self._say(SEVERITY_INFO, "Landing detected")
            self._event("landed", self.mode.label)
            delay = self.params["COM_DISARM_LAND"]
            self._disarm_at = now_s + delay if delay > 0.0 else None

    def _offboard_lost(self, now_s: float, estimate: Estimate | None) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        self.failsafe = True
        if action in (6, 7):
            self._say(SEVERITY_CRITICAL, "Failsafe: offboard lost, disarm")
            self._disarm("Disarmed by failsafe")
            self.mode = FlightMode.HOLD
            return
        mode = FlightMode.LAND if action in (3, 4) else FlightMode.HOLD
        self._say(SEVERITY_CRITICAL, f"Failsafe: offboard lost, {mode.label}")
        self._event("failsafe", f"offboard lost -> {mode.label}")
        self._enter(mode, now_s, estimate)

    # ----------------------------------------------------------------- helpers
    def _enter(self, mode: FlightMode, now_s: float, estimate: Estimate | None) -> None:
        if mode is not self.mode:
            self._event("mode", mode.label)
            if mode is not FlightMode.OFFBOARD:
                self.controller.reset_integrators()
        if mode is FlightMode.OFFBOARD:
            self.failsafe = False
        self.mode = mode
        if estimate is None:
            self._setpoint = None
            return
        position = estimate.position_enu.copy()
        self._setpoint = PositionSetpoint(position, np.zeros(3), yaw_of(estimate.quat_enu_flu))

    def _home_height(self) -> float:
        return 0.0 if self.home_enu is None else float(self.home_enu[2])

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.landed = True
        self._disarm_at = None
        self.mode = FlightMode.HOLD
        self._say(SEVERITY_INFO, text)
        self._event("disarmed", text)

    def _deny(self, text: str) -> int:
        self._say(SEVERITY_CRITICAL, text)
        self._event("denied", text)
        return DENIED

    def _say(self, severity: int, text: str) -> None:
        self.messages.append(Message(severity, text[:50]))

    def _event(self, kind: str, detail: str) -> None:
        self.events.append((kind, detail))
