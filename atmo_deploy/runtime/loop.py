"""The control loop: one controller tick per control period of vehicle time.

Ticks are driven by the ODOMETRY stamps, not by ``sleep``: the first estimate at or after the
next tick time triggers the tick; after a lost sample the schedule restarts from the late
tick, so ticks are never closer than a period.
Each tick: controller ``act`` on the latest state (ENU/FLU) -> output check -> send ->
measurements (state age, inference time, tick time) -> log. For a policy
(:class:`atmo_deploy.policy.RLController`) the log gets the observation it saw (rebuilt after
the command left, from the state and the action history before ``act``) and its clipped raw
action; the inference time is the controller's own ``infer_us`` when it has one, else the
whole ``act`` call.
"""

from __future__ import annotations

import time

import numpy as np

from atmo_deploy import contract
from atmo_deploy.control import Command, Controller, VehicleState
from atmo_deploy.runtime.links import VehicleLink
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.report import LoopStats
from atmo_deploy.runtime.safety import check_command
from atmo_deploy.runtime.telemetry import VehicleClock
from atmo_deploy.runtime.tilt import TiltActuator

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

    def would_tick(self, state_times_s: list[float]) -> list[int]:
        """Indices of the states (stamps in s, increasing) that would each start a tick if
        they were acted on one after another; the schedule does not advance."""
        saved = self.next_s
        try:
            return [i for i, stamp in enumerate(state_times_s) if self.due(stamp)]
        finally:
            self.next_s = saved


class ControllerFaultError(Exception):
    """The controller returned an invalid command (the message is the failsafe cause)."""


class ControlLoop:
    """Runs ``controller`` against ``link`` at the controller's period.

    Args:
        controller: anything implementing :class:`atmo_deploy.control.Controller`.
        link: where motor commands go.
        tilt: where tilt-rate commands go.
        clock: the vehicle clock (for state ages).
        recorder: the flight log, or None.
        send: False for a dry run (the controller runs, nothing is sent).
    """

    def __init__(self, controller: Controller, link: VehicleLink, tilt: TiltActuator,
                 clock: VehicleClock, recorder: FlightRecorder | None,
                 send: bool = True) -> None:
        self.controller = controller
        self.schedule = TickSchedule(controller.control_period)
        self.stats = LoopStats()
        self._link = link
        self._tilt = tilt
        self._clock = clock
        self._recorder = recorder
        self._send = send
        metadata = getattr(getattr(controller, "policy", None), "metadata", None) or {}
        self._layout = str(metadata.get("layout", controller.name))
        observe = getattr(controller, "observation", None)
        self._observe = observe if callable(observe) and recorder is not None else None
        self._history: np.ndarray | None = None  # action-history slots the next act() sees

    def reset(self) -> None:
        """Reset the controller (and what the loop knows of its action history)."""
        self.controller.reset()
        self._history = None

    def tick(self, state: VehicleState, received_s: float) -> Command:
        """One control step on ``state`` (received at wall time ``received_s``).

        Raises:
            ControllerFaultError: the command is not finite or out of range; nothing was sent.
        """
        if self._observe is not None and self._history is None:
            self._history = self._observe(state)[:, contract.STATE_SIZE:]  # once after reset
        started = time.perf_counter()
        try:
            command = self.controller.act(state)
        except Exception as error:  # any controller failure is a failsafe, never a crash
            raise ControllerFaultError(f"controller failed: {error}") from error
        inferred = time.perf_counter()
        cause = check_command(command)
        if cause is not None:
            raise ControllerFaultError(cause)
        if self._send:
            time_us = round(state.time_s * 1e6)
            self._tilt.send_tilt_rate(command.tilt_rate, time_us)
            self._link.send_actuators(time_us, command.motors)
        sent = time.perf_counter()
        own_us = getattr(self.controller, "infer_us", None)
        inference_us = float(own_us) if own_us is not None else (inferred - started) * 1e6
        now_s = self._clock.now(sent)
        tick_ms = (sent - received_s) * 1e3
        state_age_ms = (now_s - state.time_s) * 1e3
        self.stats.add(tick_ms, inference_us, state_age_ms)
        if self._recorder is not None:
            observation = self._logged_observation(state)
            if self._send:
                self._recorder.command(now_s, state.time_s, command.motors, command.tilt_rate)
            action = getattr(self.controller, "last_raw_action", None)
            if observation is not None and action is not None:
                self._recorder.policy_step(now_s, self._layout, observation, action)
            self._recorder.timing(now_s, state_age_ms, inference_us, tick_ms)
        return command

    def _logged_observation(self, state: VehicleState) -> np.ndarray | None:
        """What the policy saw this tick, rebuilt after the command left (off the tick's
        clock): the state part of ``state`` and the action history from before act()."""
        if self._observe is None or self._history is None:
            return None
        after = self._observe(state)  # the history now includes this tick's action
        seen = np.concatenate([after[:, :contract.STATE_SIZE], self._history], axis=1)
        self._history = after[:, contract.STATE_SIZE:]
        return seen
