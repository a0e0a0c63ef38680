"""The control loop: one controller tick per control period of vehicle time.

Ticks are driven by the ODOMETRY stamps, not by ``sleep``: the first estimate at or after the
next tick time triggers the tick; after a lost sample the schedule restarts from the late
tick, so ticks are never closer than a period.
Each tick: controller ``act`` on the latest state (ENU/FLU) -> output check -> send ->
measurements (state age, inference time, tick time) -> log.
"""

from __future__ import annotations

import time

from atmo_deploy.control import Command, Controller, VehicleState
from atmo_deploy.runtime.link import VehicleLink
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.report import LoopStats
from atmo_deploy.runtime.safety import check_command
from atmo_deploy.runtime.telemetry import VehicleClock

#: A state stamped this close before the tick time (s) still starts the tick (stamp jitter).
TICK_TOLERANCE_S = 0.002


class TickSchedule:
    """When the next tick is due, in vehicle time (s), for a period ``period_s``."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_s: float | None = None

    def due(self, state_time_s: float) -> bool:
        """True (and the schedule advances) when a state stamped ``state_time_s`` starts a tick."""
        if self.next_s is None:
            self.next_s = state_time_s
        if state_time_s < self.next_s - TICK_TOLERANCE_S:
            return False
        # After a late tick (a lost sample) the schedule restarts from it, so that no two ticks
        # are less than a period (minus the tolerance) apart, as in training.
        self.next_s = max(self.next_s + self.period_s,
                          state_time_s + self.period_s - TICK_TOLERANCE_S)
        return True


class ControllerFaultError(Exception):
    """The controller returned an invalid command (the message is the failsafe cause)."""


class ControlLoop:
    """Runs ``controller`` against ``link`` at the controller's period.

    Args:
        controller: anything implementing :class:`atmo_deploy.control.Controller`.
        link: where commands go.
        clock: the vehicle clock (for state ages).
        recorder: the flight log, or None.
        send: False for a dry run (the controller runs, nothing is sent).
    """

    def __init__(self, controller: Controller, link: VehicleLink, clock: VehicleClock,
                 recorder: FlightRecorder | None, send: bool = True) -> None:
        self.controller = controller
        self.schedule = TickSchedule(controller.control_period)
        self.stats = LoopStats()
        self.last_command: Command | None = None
        self._link = link
        self._clock = clock
        self._recorder = recorder
        self._send = send
        self._layout = str(getattr(controller, "layout", controller.name))

    def tick(self, state: VehicleState, received_s: float) -> Command:
        """One control step on ``state`` (received at wall time ``received_s``).

        Raises:
            ControllerFaultError: the command is not finite or out of range; nothing was sent.
        """
        started = time.perf_counter()
        command = self.controller.act(state)
        inferred = time.perf_counter()
        cause = check_command(command)
        if cause is not None:
            raise ControllerFaultError(cause)
        if self._send:
            self._link.send_actuators(round(state.time_s * 1e6), command.motors,
                                      command.tilt_rate)
        sent = time.perf_counter()
        self.last_command = command
        own_us = getattr(self.controller, "last_inference_us", None)
        inference_us = float(own_us) if own_us is not None else (inferred - started) * 1e6
        now_s = self._clock.now(sent)
        tick_ms = (sent - received_s) * 1e3
        state_age_ms = (now_s - state.time_s) * 1e3
        self.stats.add(tick_ms, inference_us, state_age_ms)
        if self._recorder is not None:
            if self._send:
                self._recorder.command(now_s, state.time_s, command.motors, command.tilt_rate)
            observation = getattr(self.controller, "last_observation", None)
            action = getattr(self.controller, "last_action", None)
            if observation is not None and action is not None:
                self._recorder.policy_step(now_s, self._layout, observation, action)
            self._recorder.timing(now_s, state_age_ms, inference_us, tick_ms)
        return command
