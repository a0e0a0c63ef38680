"""``MPCController``: the paper's nonlinear MPC for morpho-transition behind the controller seam.

Each :meth:`MPCController.act` converts the :class:`~atmo_deploy.control.VehicleState` (ENU/FLU)
into the MPC state (NED/FRD, ZYX Euler, relative to the goal), builds the descent reference, the
predicted tilt and the blended weights along the horizon, performs one RTI step and returns the
first input. The tilt command follows the tilt rule. The MPC engages (starts its descent
reference) at the first :meth:`MPCController.act` after :meth:`MPCController.reset`.

Once the lowest wheel point is within ``grounded_clearance_m`` of the ground the robot is
grounded for the rest of the flight: motors 0, tilt rule, no more solves.

Failures (a QP that does not converge, a diverged plan, a non-finite state) never raise: the
controller keeps following the last feasible plan for up to ``max_hold_ticks`` ticks, then
commands the failsafe: the hover command at the last finite tilt and tilt rate -1 (back towards
flight, as the hardware MPC does on a solver failure). See docs/mpc.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, quat_to_euler_zyx
from atmo_deploy.mpc.cost import BlendedCost, blend, stage_weights
from atmo_deploy.mpc.model import NU, PredictionModel
from atmo_deploy.mpc.reference import (
    DescentReference,
    ReferenceConfig,
    predicted_tilt,
    tilt_rate_command,
)
from atmo_deploy.mpc.solver import RTISolver, SolverOptions
from atmo_deploy.vehicle import Vehicle


@dataclass(frozen=True)
class MPCConfig:
    """Everything that configures :class:`MPCController`.

    Attributes:
        solver: horizon, discretisation and QP solver.
        cost: blended cost weights and blending heights.
        reference: descent and tilt reference.
        control_period_s: period (s) at which :meth:`MPCController.act` is called (the
            runtime's 50 Hz tick).
        max_hold_ticks: after a failed RTI step, ticks during which the last feasible plan is
            followed before the failsafe command.
        motor_lag: predict the motors' first-order lag (vehicle T_m) with four more states,
            estimated from the controller's own commands; False = instantaneous motors, as
            the paper's MPC.
    """

    solver: SolverOptions = field(default_factory=SolverOptions)
    cost: BlendedCost = field(default_factory=BlendedCost)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    control_period_s: float = 0.02
    max_hold_ticks: int = 10
    motor_lag: bool = False


def mpc_state(state: VehicleState) -> np.ndarray:
    """MPC state (12,) of a vehicle state: NED position rel. goal, (psi, theta, phi), v, omega."""
    position = enu_to_ned(np.asarray(state.position_enu) - np.asarray(state.goal_enu))
    roll, pitch, yaw = quat_to_euler_zyx(quat_enu_flu_to_ned_frd(state.quat_enu_flu))
    return np.concatenate([position, [yaw, pitch, roll], enu_to_ned(state.velocity_enu),
                           flu_to_frd(state.rates_flu)])


class MPCController:
    """Nonlinear MPC (multiple shooting, RTI) implementing the ``Controller`` protocol.

    Args:
        vehicle: parameters of the prediction model (the nominal vehicle).
        config: MPC configuration; None = defaults (the paper's horizon and weights).

    Attributes:
        last_solve_ms: wall time of the last :meth:`act` (ms): linearisation, condensing, QP.
        last_solve_cpu_ms: CPU time of this thread in the last :meth:`act` (ms); unlike the
            wall time it leaves out time during which other processes held the core.
        last_status: ``"ok"``, ``"hold"`` (following the last feasible plan), ``"failsafe"`` or
            ``"grounded"``.
        last_plan: states (N + 1, nx) of the last feasible plan (NED/FRD, rel. goal).
        last_inputs: inputs (N, 4) of the last feasible plan (normalised, PX4 order).
    """

    name = "mpc"

    def __init__(self, vehicle: Vehicle, config: MPCConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or MPCConfig()
        self.control_period = self.config.control_period_s
        options = self.config.solver
        self.model = PredictionModel(vehicle, options.interval_s, options.integrator_steps,
                                     options.compile_linearisation, self.config.motor_lag)
        self._motor_filter = 1.0 - np.exp(-self.control_period / vehicle.rotors.time_constant)
        self._solver = RTISolver(self.model, options)
        self._reference = DescentReference(self.config.reference)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start, the reference start and the failure counter."""
        self._engaged = False
        self._last_time_s = 0.0
        self._hold_ticks = 0
        self._grounded = False
        self._last_height_m = 0.0
        self._last_tilt_rad = 0.0
        self._motor_estimate = np.zeros(NU)
        self.last_solve_ms = 0.0
        self.last_solve_cpu_ms = 0.0
        self.last_status = "ok"
        self.last_plan = self._solver.states.copy()
        self.last_inputs = self._solver.inputs.copy()

    def act(self, state: VehicleState) -> Command:
        """One MPC tick: the command for the next control period (never raises)."""
        started, started_cpu = time.perf_counter(), time.thread_time()
        try:
            command = self._act(state)
        except (ValueError, FloatingPointError, RuntimeError, np.linalg.LinAlgError):
            command = self._fallback(state)
        self._motor_estimate += self._motor_filter * (command.motors - self._motor_estimate)
        self.last_solve_ms = (time.perf_counter() - started) * 1e3
        self.last_solve_cpu_ms = (time.thread_time() - started_cpu) * 1e3
        return command

    def _act(self, state: VehicleState) -> Command:
        x = mpc_state(state)
        tilt = float(state.tilt_rad)
        if not (np.all(np.isfinite(x)) and np.isfinite(tilt) and np.isfinite(state.time_s)):
            return self._fallback(state)
        height = -x[2]
        self._last_height_m = height
        self._last_tilt_rad = tilt
        grounded = self.model.wheel_clearance(x, tilt) < self.config.reference.grounded_clearance_m
        self._grounded |= grounded and self._engaged
        if self._grounded:
            self.last_status = "grounded"
            return self._command(np.zeros(NU), tilt, height)
        if not self._engaged:
            self._engage(state.time_s, x, tilt)
        else:
            self._solver.shift(state.time_s - self._last_time_s)
        self._last_time_s = state.time_s
        # Keep yaw continuous with the warm start (Euler yaw wraps at +-pi).
        x[3] = self._solver.states[0, 3] + np.angle(np.exp(1j * (x[3] - self._solver.states[0, 3])))
        if self.config.motor_lag:
            x = np.concatenate([x, self._motor_estimate])
        result = self._solver.step(x, *self._stage_problem(state.time_s, height, tilt))
        if not result.success:
            return self._fallback(state)
        self._hold_ticks = 0
        self.last_status = "ok"
        self.last_plan, self.last_inputs = result.states, result.inputs
        return self._command(result.inputs[0], tilt, height)

    def _engage(self, time_s: float, x: np.ndarray, tilt: float) -> None:
        self._engaged = True
        self._reference.start(time_s, -x[2], x[3])
        hover = np.full(NU, min(self.model.hover_command(tilt), 1.0))
        self._motor_estimate = hover.copy()  # handed over in hover
        self._solver.initialise(np.concatenate([x, hover])[:self.model.nx], hover)

    def _stage_problem(self, time_s: float, height: float, tilt: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        options = cfg.solver
        heights = -self._solver.states[:, 2]
        heights[0] = height
        tilts = predicted_tilt(cfg.reference, tilt, heights, options.interval_s,
                               self.vehicle.tilt.rate_limit, self.vehicle.tilt.max_angle,
                               cfg.cost.transition_height_m)
        # One alpha from the current state for the whole horizon, as the paper's MPC.
        alpha = np.full(options.nodes + 1, blend(cfg.cost, height, tilt))
        q, r = stage_weights(cfg.cost, alpha)
        q[-1] *= cfg.cost.terminal_scale
        reference = self._reference.states(time_s, tilts, options.interval_s)
        extra = self.model.nx - q.shape[1]  # motor states: not weighted
        return (np.pad(reference, ((0, 0), (0, extra))), np.pad(q, ((0, 0), (0, extra))),
                r[:-1], tilts)

    def _command(self, motors: np.ndarray, tilt: float, height: float) -> Command:
        rate = tilt_rate_command(self.config.reference, tilt, height,
                                 self.config.cost.transition_height_m)
        return Command(motors=np.clip(motors, 0.0, 1.0), tilt_rate=rate)

    def _fallback(self, state: VehicleState) -> Command:
        """Follow the last feasible plan for a while, then the failsafe command."""
        if self._engaged and self._hold_ticks < self.config.max_hold_ticks:
            self._hold_ticks += 1
            self.last_status = "hold"
            if np.isfinite(state.time_s):
                self._solver.shift(state.time_s - self._last_time_s)
                self._last_time_s = state.time_s
            return self._command(self._solver.inputs[0], self._last_tilt_rad,
                                 self._last_height_m)
        self.last_status = "failsafe"
        hover = min(self.model.hover_command(self._last_tilt_rad), 1.0)
        return Command(motors=np.full(NU, hover), tilt_rate=-1.0)
