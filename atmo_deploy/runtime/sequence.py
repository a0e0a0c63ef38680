"""The flight sequence of ``atmo-deploy fly``, as the paper's hardware runs were flown.

connect -> wait for the estimate -> pre-arm checks -> arm -> take off to the hand-over
altitude in the vehicle's own mode (AUTO.TAKEOFF, then Hold) -> stream setpoints > 1 s ->
OFFBOARD -> the controller flies -> touchdown -> cut thrust -> disarm -> report.

Any safety monitor firing after arming starts the failsafe: stop streaming actuators (the
motors never stay at the last controller command), command Land (or Hold), wait for the
landing and disarm. Waits are in vehicle time (:class:`VehicleClock`), command retries in wall
time (0.5 s per try, as MAVSDK).

The sequence speaks only the link-neutral verbs of :class:`VehicleLink` and
:class:`TiltActuator`; it knows no wire (MAVLink or DDS).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from atmo_deploy.control import Command, Controller, VehicleState
from atmo_deploy.errors import AtmoError
from atmo_deploy.landing import TouchdownTracker
from atmo_deploy.px4.commands import CommandId
from atmo_deploy.px4.modes import FlightMode, LandedState
from atmo_deploy.runtime.contact import ContactEstimator
from atmo_deploy.runtime.links import (
    CommandAck,
    LinkEvent,
    LinkFault,
    LinkNotice,
    Odometry,
    StatusText,
    TiltFeedback,
    VehicleLink,
)
from atmo_deploy.runtime.loop import ControllerFaultError, ControlLoop, TickSchedule
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.report import FlightReport
from atmo_deploy.runtime.safety import (
    SafetyLimits,
    SignalMonitor,
    check_envelope,
    check_heartbeat,
    check_rc_handover,
    check_stale,
    check_telemetry,
    odometry_silence_s,
)
from atmo_deploy.runtime.telemetry import Telemetry
from atmo_deploy.runtime.tilt import TiltActuator
from atmo_deploy.runtime.tilt.vehicle import VehicleTilt
from atmo_deploy.vehicle import Vehicle, load_model, static_hover_trim

#: Python's GIL hand-over interval during a flight (s; default 5 ms): the flight-log thread
#: must not keep the control loop waiting for the interpreter that long.
GIL_SWITCH_INTERVAL_S = 0.0002
#: After a failsafe landing, how long a vehicle that has disarmed itself is given to report its
#: landed state (vehicle s): PX4 streams it at 1 Hz (EXTENDED_SYS_STATE), apart from the armed
#: flag, so the disarm can arrive first.
LANDED_STATE_AFTER_DISARM_S = 2.0


@dataclass(frozen=True)
class FlyConfig:
    """What one flight does.

    Attributes:
        goal_xy_enu: landing goal (m, world ENU x east, y north, relative to the estimator's
            origin, i.e. the take-off point).
        takeoff_alt_m: hand-over height above home (m).
        failsafe_mode: the flight controller's mode on failsafe: LAND or HOLD.
        limits: failsafe thresholds.
        dry_run: check everything and run the controller on live telemetry without arming.
        dry_run_s: how long the dry run runs the controller (vehicle s).
        stream_before_offboard_s: setpoint stream before switching to OFFBOARD (vehicle s;
            PX4 needs > 1 s).
        max_offboard_s: failsafe when there is no touchdown after this long (vehicle s).
        connect_timeout_s: wait for the vehicle's HEARTBEAT (wall s).
        ready_timeout_s: wait for a ready estimate and steady telemetry (vehicle s).
        takeoff_timeout_s: wait for the hand-over height (vehicle s).
        landing_timeout_s: wait for the landing after a failsafe (vehicle s).
        estimate_window_s: telemetry observed before the pre-arm checks (vehicle s).
    """

    goal_xy_enu: tuple[float, float] = (0.0, 0.0)
    takeoff_alt_m: float = 1.25
    failsafe_mode: FlightMode = FlightMode.LAND
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    dry_run: bool = False
    dry_run_s: float = 3.0
    stream_before_offboard_s: float = 1.2
    max_offboard_s: float = 20.0
    connect_timeout_s: float = 10.0
    ready_timeout_s: float = 20.0
    takeoff_timeout_s: float = 20.0
    landing_timeout_s: float = 60.0
    estimate_window_s: float = 1.0


class FailsafeError(Exception):
    """A safety monitor fired; the message is the cause."""


class _TouchdownError(Exception):
    """The controller's flight ended on the ground."""


@dataclass(frozen=True)
class Activity:
    """What the sequence does on each control tick, and the schedule of those ticks.

    Attributes:
        schedule: when ticks are due (vehicle time).
        on_tick: called with the estimate that starts a tick.
    """

    schedule: TickSchedule
    on_tick: Callable[[Odometry], None]


class FlightSequence:
    """Flies one flight over ``link`` with ``controller`` (see the module docstring).

    Args:
        link: the connection to the flight controller.
        controller: the controller flown in OFFBOARD.
        vehicle: the vehicle parameters (tilt range, control period, model for contact).
        config: what to fly.
        recorder: the flight log, or None.
        say: where progress lines go.
        vehicle_alive: called while waiting for the first HEARTBEAT; raises AtmoError when the
            vehicle cannot come (``--sim``: the emulator process exited).
        tilt: who drives the tilt (default: the vehicle link's own tilt channel).
    """

    def __init__(self, link: VehicleLink, controller: Controller, vehicle: Vehicle,
                 config: FlyConfig, recorder: FlightRecorder | None = None,
                 say: Callable[[str], None] = print,
                 vehicle_alive: Callable[[], None] | None = None,
                 tilt: TiltActuator | None = None) -> None:
        self.link = link
        self.tilt = tilt if tilt is not None else VehicleTilt(link)
        self.controller = controller
        self.vehicle = vehicle
        self.config = config
        self.recorder = recorder
        self.say = say
        self._vehicle_alive = vehicle_alive
        goal = np.array([config.goal_xy_enu[0], config.goal_xy_enu[1], 0.0])
        self.telemetry = Telemetry(goal)
        self.report = FlightReport(controller=controller.name, dry_run=config.dry_run,
                                   log=str(recorder.path) if recorder else None)
        self.signals = SignalMonitor()
        self._acks: list[CommandAck] = []
        self._link_faults: list[str] = []  # LinkFault causes (fail safe on them once armed)
        self._activity: Activity | None = None
        self._safety_armed = False  # a failsafe is needed from here on (armed)
        self._monitoring = False  # stale-estimate and heartbeat monitors active
        self._schedule = TickSchedule(controller.control_period)
        self._loop = ControlLoop(controller, link, self.tilt, self.telemetry.clock, recorder,
                                 send=not config.dry_run)
        self._contact = ContactEstimator(vehicle)
        self._model = load_model(vehicle)
        self._warm_up()
        self._tracker = TouchdownTracker(1)
        self._offboard_start_s: float | None = None
        self._offboard_confirmed = False  # a HEARTBEAT has shown OFFBOARD
        self._heartbeat_sent_s = -math.inf

    def _warm_up(self) -> None:
        """One throw-away ``act`` (first inference allocates), then reset."""
        state = VehicleState(time_s=0.0, position_enu=np.array([0.0, 0.0, 1.25]),
                             quat_enu_flu=np.array([1.0, 0.0, 0.0, 0.0]),
                             velocity_enu=np.zeros(3), rates_flu=np.zeros(3), tilt_rad=0.0,
                             goal_enu=self.telemetry.goal_enu)
        try:
            self.controller.act(state)
        except Exception as error:
            raise AtmoError(f"controller {self.controller.name} fails on a hover state: "
                            f"{error}") from error
        self.controller.reset()

    # ----------------------------------------------------------------------------- flight
    def run(self) -> FlightReport:
        """Fly (or dry-run) and return the report; raises AtmoError when refusing to arm."""
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)  # the loop gets the GIL back quickly
        with self.signals:
            try:
                self._prepare()
                if self.config.dry_run:
                    self._dry_run()
                else:
                    self._fly()
            finally:
                sys.setswitchinterval(switch_interval)
                self.report.add_loop_stats(self._loop.stats)
                self.report.speed_factor = round(self.telemetry.clock.rate, 2)
                self.report.rejected_messages = self.link.rejected_messages()
                if self.report.rejected_messages:
                    self._event("rejected_messages", ", ".join(
                        f"{k} {v}" for k, v in self.report.rejected_messages.items()))
        return self.report

    def _prepare(self) -> None:
        cfg = self.config
        period = self.vehicle.simulation.control_period
        if not math.isclose(self.controller.control_period, period, rel_tol=1e-6):
            raise AtmoError(f"controller {self.controller.name} runs at "
                            f"{self.controller.control_period * 1e3:.1f} ms, the vehicle's "
                            f"control period is {period * 1e3:.1f} ms")
        self._phase("connect", "waiting for the vehicle's heartbeat")
        self._wait_wall(lambda: self.telemetry.status.heartbeat_s is not None,
                        cfg.connect_timeout_s,
                        f"no HEARTBEAT from a vehicle within {cfg.connect_timeout_s:.0f} s")
        self._phase("estimate", "waiting for the state estimate and tilt feedback")
        self._wait(lambda: (self.telemetry.odometry_span_s() >= cfg.estimate_window_s
                            and self.telemetry.status.prearm_ok),
                   cfg.ready_timeout_s, self._not_ready_reason)
        cause = check_telemetry(self.telemetry, cfg.limits,
                                (self.vehicle.tilt.min_angle, self.vehicle.tilt.max_angle))
        if cause is not None:
            raise AtmoError(f"refusing to arm: {cause}")
        self._phase("checks", f"pre-arm checks passed (ODOMETRY "
                    f"{self.telemetry.odometry_rate_hz():.0f} Hz, tilt "
                    f"{math.degrees(self.telemetry.tilt.angle_rad):.1f} deg)")

    def _not_ready_reason(self) -> str:
        if self.telemetry.odometry is None:
            return "refusing to arm: no ODOMETRY from the vehicle"
        if self.telemetry.tilt is None:
            return "refusing to arm: no tilt-angle feedback from the vehicle"
        if not self.telemetry.status.prearm_ok:
            return "refusing to arm: the vehicle's pre-arm checks fail (estimate not ready)"
        return (f"refusing to arm: ODOMETRY arrives at {self.telemetry.odometry_rate_hz():.1f}"
                " Hz of vehicle time")

    def _dry_run(self) -> None:
        self._phase("dry-run", f"running {self.controller.name} on live telemetry for "
                    f"{self.config.dry_run_s:.1f} s without arming")
        self._loop.reset()
        self._activity = Activity(self._loop.schedule, self._control)
        self._monitoring = True
        start = self.telemetry.clock.now()
        try:
            self._wait(lambda: self.telemetry.clock.now() - start >= self.config.dry_run_s,
                       self.config.dry_run_s + 5.0, "dry run: telemetry stopped")
        except FailsafeError as error:
            self.report.failsafe = str(error)
        self._activity = None
        self._phase("dry-run", "done, nothing was armed")

    def _fly(self) -> None:
        try:
            self._arm_and_take_off()
            self._hand_over()
            self._phase("offboard", f"{self.controller.name} is flying")
            self._wait(lambda: False, self.config.max_offboard_s,
                       f"no touchdown after {self.config.max_offboard_s:.0f} s in offboard",
                       failsafe=True)
        except _TouchdownError:
            try:
                self._land_and_disarm()
            except FailsafeError as error:
                self._failsafe(str(error))
        except FailsafeError as error:
            self._failsafe(str(error))

    def _arm_and_take_off(self) -> None:
        cfg = self.config
        self._phase("arm", "arming")
        self._command(self.link.arm, "arm")
        self._safety_armed = True
        self._monitoring = True
        self._wait(lambda: self.telemetry.status.armed, 5.0, "the vehicle did not report armed",
                   failsafe=True)
        self._phase("takeoff", f"taking off to {cfg.takeoff_alt_m:.2f} m in the vehicle's "
                    "own take-off mode")
        self._command(lambda: self.link.take_off(cfg.takeoff_alt_m), "take-off")

        def at_height() -> bool:
            state = self.telemetry.state()
            return (state is not None and self.telemetry.status.mode is FlightMode.HOLD
                    and state.position_enu[2] >= cfg.takeoff_alt_m - 0.1
                    and float(np.linalg.norm(state.velocity_enu)) < 0.2)

        self._wait(at_height, cfg.takeoff_timeout_s,
                   f"did not reach {cfg.takeoff_alt_m:.2f} m in hold within "
                   f"{cfg.takeoff_timeout_s:.0f} s", failsafe=True)

    def _hand_over(self) -> None:
        cfg = self.config
        tilt = self.telemetry.tilt.angle_rad if self.telemetry.tilt else 0.0
        trim = static_hover_trim(self._model, tilt)
        hold = Command(motors=trim, tilt_rate=0.0)
        self._phase("stream", f"streaming the hover trim for {cfg.stream_before_offboard_s:.1f}"
                    " s before offboard")
        self._activity = Activity(self._schedule, lambda odo: self._stream(hold))
        start = self.telemetry.clock.now()
        self._wait(lambda: self.telemetry.clock.now() - start >= cfg.stream_before_offboard_s,
                   cfg.stream_before_offboard_s + 5.0, "telemetry stopped while streaming",
                   failsafe=True)
        cause = check_rc_handover(self.telemetry, cfg.limits)
        if cause is not None:
            raise FailsafeError(f"no hand-over: {cause}")
        self._command(lambda: self.link.set_mode(FlightMode.OFFBOARD), "switch to offboard")
        self._offboard_start_s = self.telemetry.clock.now()
        self.report.offboard_start_s = round(self._offboard_start_s, 3)
        self._loop.reset()
        self._activity = Activity(self._loop.schedule, self._control)

    # --------------------------------------------------------------------- activities
    def _stream(self, command: Command) -> None:
        state = self.telemetry.state()
        if state is not None:
            time_us = round(state.time_s * 1e6)
            self.tilt.send_tilt_rate(command.tilt_rate, time_us)
            self.link.send_actuators(time_us, command.motors)
            if self.recorder is not None:
                self.recorder.command(self.telemetry.clock.now(), state.time_s, command.motors,
                                      command.tilt_rate)

    def _control(self, odo: Odometry) -> None:
        state = self.telemetry.state()
        if state is None:
            return
        if not self.config.dry_run:
            cause = (check_envelope(state, self.config.limits) or self._check_mode()
                     or check_rc_handover(self.telemetry, self.config.limits))
            if cause is not None:
                raise FailsafeError(cause)
        try:
            self._loop.tick(state, odo.received_s)
        except ControllerFaultError as error:
            raise FailsafeError(str(error)) from None
        if not self.config.dry_run:
            self._track_touchdown(state)

    def _check_mode(self) -> str | None:
        """The vehicle left OFFBOARD on its own (RC switch, its own failsafe)."""
        mode = self.telemetry.status.mode
        if mode is FlightMode.OFFBOARD:
            self._offboard_confirmed = True
        elif self._offboard_confirmed:
            name = mode.name if mode is not None else "unknown"
            return f"the vehicle left offboard (now {name})"
        return None

    def _track_touchdown(self, state: VehicleState) -> None:
        clearance = self._contact.clearance(state)
        distance = float(np.linalg.norm(state.position_enu[:2] - state.goal_enu[:2]))
        wheel, base = clearance.wheel_contact, clearance.base_contact
        if not (wheel or base) and self.telemetry.status.landed is LandedState.ON_GROUND:
            # the vehicle's land detector knows better than a biased estimate: the lower of
            # wheels and base is what rests on the ground
            wheel = clearance.wheel_m <= clearance.base_m
            base = not wheel
        self._tracker.update(state.time_s, np.array([wheel]), np.array([base]),
                             np.array([state.tilt_rad]), np.array([state.velocity_enu[2]]),
                             np.array([distance]))
        if wheel or base:
            raise _TouchdownError

    # ---------------------------------------------------------------------- endings
    def _land_and_disarm(self) -> None:
        now = self.telemetry.clock.now()
        self.report.offboard_s = now - (self._offboard_start_s or now)
        outcome = self._tracker.outcome()
        touched = bool(outcome.touched_down[0])
        if touched:
            self.report.touchdown_tilt_deg = math.degrees(outcome.touchdown_tilt_rad[0])
            self.report.touchdown_speed = float(outcome.touchdown_speed[0])
            self.report.distance_to_goal = float(outcome.touchdown_distance[0])
        self.report.success = bool(outcome.success[0])
        self.report.landed_by = "controller"
        detail = ("wheels" if touched and not outcome.belly_landing[0] else "base") + (
            f" down at tilt {self.report.touchdown_tilt_deg or 0.0:.1f} deg")
        self._phase("touchdown", f"{detail}; cutting thrust")
        zero = Command(motors=np.zeros(4), tilt_rate=0.0)
        self._activity = Activity(self._schedule, lambda odo: self._stream(zero))
        self._disarm()
        self._activity = None
        self._final_distance()

    def _disarm(self) -> None:
        """ARM_DISARM(0) until accepted (forced after 3 s of refusals on the ground)."""
        start = self.telemetry.clock.now()
        while self.telemetry.status.armed:
            forced = self.telemetry.clock.now() - start > 3.0
            ack = self._command(lambda f=forced: self.link.disarm(force=f), "disarm",
                                required=False)
            if ack is not None and ack.accepted:
                try:
                    self._wait(lambda: not self.telemetry.status.armed, 3.0,
                               "no HEARTBEAT confirms the disarm", safety=False)
                except FailsafeError as error:
                    self.say(f"disarm accepted, but {error}")
                break
            self._pause(0.2)
        self._phase("disarmed", "motors off")

    def _failsafe(self, cause: str) -> None:
        """Stop the actuators, command the failsafe mode, wait for landing, disarm."""
        self._activity = None  # never another actuator setpoint from here on
        self.link.stop_actuators()
        self.tilt.stop()
        now = self.telemetry.clock.now()
        self.report.failsafe = cause
        if self._offboard_start_s is not None and self.report.landed_by is None:
            self.report.offboard_s = now - self._offboard_start_s
        if cause.startswith("stale estimate") and self.telemetry.odometry is not None:
            silence = odometry_silence_s(self.telemetry, time.perf_counter())
            self.report.failsafe_latency_ms = round(silence * 1e3, 1)
        mode = self.config.failsafe_mode
        self._event("failsafe", cause)
        self.say(f"FAILSAFE: {cause} -> commanding {mode.name}, actuator stream stopped")
        self._request_mode(mode)
        self._phase("failsafe", f"commanded {mode.name}")
        if mode is FlightMode.LAND or self.signals.count > 0:
            self._wait_landed(mode)
        else:
            self._command(lambda: self._request_mode(mode), f"switch to {mode.name}",
                          required=False)
            self._phase("hold", "the vehicle holds; land it with the RC")
        if self.telemetry.status.armed and self.telemetry.status.landed is LandedState.ON_GROUND:
            try:
                self._disarm()
            except FailsafeError as error:
                self.say(f"could not disarm: {error}")
        if self.report.landed_by != "controller":  # a failsafe after touchdown keeps it
            self.report.success = False
            self.report.landed_by = ("failsafe" if self.telemetry.status.landed
                                     is LandedState.ON_GROUND else None)
        self._final_distance()

    def _wait_landed(self, mode: FlightMode) -> None:
        self._phase("landing", f"waiting for the vehicle to land in {mode.name}")
        signals_seen = self.signals.count
        resent = [time.perf_counter()]
        disarmed_at: list[float] = []

        def landed() -> bool:
            status = self.telemetry.status
            if status.mode is not mode and status.armed and time.perf_counter() - resent[0] > 0.5:
                self._request_mode(mode)  # the ACK may have been lost
                resent[0] = time.perf_counter()
            if not status.armed and not disarmed_at:
                disarmed_at.append(self.telemetry.clock.now())
            disarmed_long = (bool(disarmed_at) and self.telemetry.clock.now() - disarmed_at[0]
                             > LANDED_STATE_AFTER_DISARM_S)
            return (status.landed is LandedState.ON_GROUND or disarmed_long
                    or self.signals.count > signals_seen)

        try:
            self._wait(landed, self.config.landing_timeout_s, "no landing", safety=False)
        except FailsafeError:
            self.say(f"the vehicle has not landed after {self.config.landing_timeout_s:.0f} s; "
                     f"leaving it in {mode.name}")

    def _request_mode(self, mode: FlightMode) -> CommandId:
        """Land with the land verb, any other mode with set_mode."""
        return self.link.land() if mode is FlightMode.LAND else self.link.set_mode(mode)

    def _final_distance(self) -> None:
        state = self.telemetry.state()
        if state is not None:
            self.report.final_distance_to_goal = float(
                np.linalg.norm(state.position_enu[:2] - state.goal_enu[:2]))

    # ---------------------------------------------------------------------- plumbing
    def _phase(self, kind: str, detail: str) -> None:
        self._event("phase", f"{kind}: {detail}")
        self.say(f"[{self.telemetry.clock.now():7.2f} s] {kind}: {detail}")

    def _event(self, kind: str, detail: str) -> None:
        if self.recorder is not None:
            self.recorder.event(self.telemetry.clock.now(), kind, detail)

    def _pump(self, timeout_s: float = 0.001) -> None:
        """Receive what is waiting, run the current activity's tick on the newest estimate
        that starts one, then log what arrived; keep the heartbeat.

        Of the ticks one batch would start, only the last runs: when the loop fell behind (a
        CPU stall, a burst), the queued estimates are not flown one by one, each staler than
        the last (the state age would grow without bound); the ticks they would have started
        are skipped like lost samples, and counted. A batch normally starts one tick or none,
        so the schedule is that of a loop that keeps up.
        """
        wall = time.perf_counter()
        if wall - self._heartbeat_sent_s >= 1.0 / max(1.0, self.telemetry.clock.rate):
            self.link.send_heartbeat()
            self._heartbeat_sent_s = wall
        received: list[LinkEvent] = []
        try:
            batch = list(self.link.poll(timeout_s))
            activity = self._activity
            tick_on = None if activity is None else self._last_tick(batch, activity)
            for event in batch:
                self._refresh_tilt(received)
                self.telemetry.update(event)
                received.append(event)
                if event is tick_on:
                    activity.schedule.due(tick_on.time_us * 1e-6)
                    activity.on_tick(tick_on)
                elif isinstance(event, CommandAck):
                    self._acks.append(event)
                elif isinstance(event, LinkFault):
                    self._link_faults.append(event.cause)
                    if self._safety_armed and self._activity is not None:
                        raise FailsafeError(event.cause)  # before any later event acts
            self._refresh_tilt(received)
        finally:
            self._log_received(received)

    def _last_tick(self, batch: list[LinkEvent], activity: Activity) -> Odometry | None:
        """The estimate of ``batch`` that starts the last of the ticks the batch would start
        (None: no tick); the earlier ones are counted as skipped."""
        newest_us = -1 if self.telemetry.odometry is None else self.telemetry.odometry.time_us
        fresh: list[Odometry] = []
        for event in batch:
            if isinstance(event, Odometry) and event.time_us > newest_us:
                fresh.append(event)
                newest_us = event.time_us
        ticks = activity.schedule.would_tick([odo.time_us * 1e-6 for odo in fresh])
        if not ticks:
            return None
        self._loop.stats.skipped_ticks += len(ticks) - 1
        return fresh[ticks[-1]]

    def _refresh_tilt(self, received: list[LinkEvent]) -> None:
        """Fold a new reading of the tilt actuator into the telemetry (and the log)."""
        reading: TiltFeedback | None = self.tilt.tilt_angle()
        if reading is not None and reading is not self.telemetry.tilt:
            self.telemetry.update(reading)
            received.append(reading)

    def _log_received(self, events: list[LinkEvent]) -> None:
        for event in events:
            if self.recorder is not None:
                self.recorder.link_event(event, self.telemetry.clock.now(event.received_s))
            if isinstance(event, StatusText):
                self._event("statustext", event.text)
                self.say(f"  vehicle: {event.text}")
            elif isinstance(event, LinkNotice):
                self._event(event.kind, event.detail)
                self.say(f"  link: {event.detail}")

    def _check_safety(self) -> None:
        """Raise FailsafeError when a monitor fires (stale estimate and heartbeat only while
        monitoring: in flight and in a dry run); a signal before arming is an AtmoError."""
        cause = self.signals.check()
        if cause is None and self._link_faults and self._safety_armed:
            cause = self._link_faults[0]
        if cause is not None and not self._safety_armed:
            raise AtmoError(f"interrupted ({self.signals.received}) before arming; nothing was "
                            "flown")
        if cause is None:
            cause = self.tilt.fault()  # a stalled or unreachable tilt motor
            if cause is not None and not self._safety_armed:
                raise AtmoError(f"refusing to fly: {cause}")
        if cause is None and self._monitoring:
            cause = self._check_links()
        if cause is not None:
            raise FailsafeError(cause)

    def _check_links(self) -> str | None:
        """Stale estimate or lost heartbeat. Before declaring either, read what the kernel
        already holds once more: a stall of this process must not look like a silent vehicle."""
        limits = self.config.limits
        for attempt in range(2):
            cause = (check_stale(self.telemetry, limits, time.perf_counter())
                     or check_heartbeat(self.telemetry, limits, time.perf_counter()))
            if cause is None or attempt == 1:
                return cause
            self._pump(0.0)
        return None

    def _wait(self, condition: Callable[[], bool], timeout_s: float,
              reason: str | Callable[[], str], failsafe: bool = False,
              safety: bool = True) -> None:
        """Pump until ``condition`` holds, for at most ``timeout_s`` of vehicle time.

        On timeout raise FailsafeError(reason) when ``failsafe`` or not ``safety`` (the callers
        that are already landing), else AtmoError(reason) (a refusal before arming).
        """
        clock = self.telemetry.clock
        start = clock.now() if clock.synced else None
        start_wall = time.perf_counter()
        while True:
            self._pump()
            if safety:
                self._check_safety()
            if condition():
                return
            if start is None and clock.synced:
                start = clock.now()  # vehicle time counts from the first stamped message
            elapsed = (clock.now() - start if start is not None
                       else time.perf_counter() - start_wall)
            if elapsed > timeout_s:
                text = reason() if callable(reason) else reason
                if failsafe or not safety:
                    raise FailsafeError(text)
                raise AtmoError(text)

    def _pause(self, duration_s: float) -> None:
        """Keep pumping for ``duration_s`` of vehicle time (no safety checks)."""
        until = self.telemetry.clock.now() + duration_s
        self._wait(lambda: self.telemetry.clock.now() >= until, duration_s + 2.0,
                   "telemetry stopped", safety=False)

    def _wait_wall(self, condition: Callable[[], bool], timeout_s: float, reason: str) -> None:
        deadline = time.perf_counter() + timeout_s
        while not condition():
            self._pump(0.01)
            self._check_safety()
            if self._vehicle_alive is not None:
                self._vehicle_alive()
            if time.perf_counter() > deadline:
                raise AtmoError(reason)

    def _command(self, send: Callable[[], CommandId], what: str,
                 required: bool = True, tries: int = 4) -> CommandAck | None:
        """Send a command (a link verb, which names the command its ACK answers) until its ACK
        arrives (0.5 s wall per try).

        When ``required``, safety is checked meanwhile, and a refusal or no answer is a
        FailsafeError after arming and an AtmoError before. Otherwise returns the ACK or None.
        """
        for _ in range(tries):
            self._acks.clear()
            command_id = send()
            deadline = time.perf_counter() + 0.5
            while time.perf_counter() < deadline:
                self._pump()
                if required:
                    self._check_safety()
                ack = next((a for a in self._acks if a.command == command_id), None)
                if ack is None:
                    continue
                if ack.accepted or not required:
                    return ack
                self._refuse(f"the vehicle refused to {what} (result {ack.result})")
        if required:
            self._refuse(f"no answer from the vehicle to {what}")
        return None

    def _refuse(self, text: str) -> None:
        if self._safety_armed:
            raise FailsafeError(text)
        raise AtmoError(f"refusing to fly: {text}")
