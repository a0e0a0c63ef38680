"""Real-time iteration (RTI) for the multiple-shooting OCP: one Gauss-Newton SQP step per tick.

The OCP (atmo-robot.md section 7, the paper's "Model Predictive Controller")::

    min   sum_k |x_k - r_k|^2_Q_k + |u_k|^2_R_k  +  |x_N - r_N|^2_Q_N
    s.t.  x_0 = x_measured,  x_{k+1} = F(x_k, u_k, tilt_k),  0 <= u_k <= 1,   k = 0..N-1

with F the RK4 shooting integrator of :class:`~atmo_deploy.mpc.model.PredictionModel`. Each
tick linearises every shooting interval at the warm-start trajectory (x_bar, u_bar) (one
mapped CasADi call), keeps the shooting gaps d_k = F(x_bar_k, u_bar_k) - x_bar_{k+1}, condenses
the states out (as acados' FULL_CONDENSING) and solves the dense box-constrained QP in the
input steps with DAQP (bundled with CasADi). The new trajectory is the QP's linear prediction,
which is the next tick's warm start after a time shift.

The condensing is small dense linear algebra; OpenBLAS would spread its larger products over
threads, which costs several milliseconds on a loaded 2-core machine, so the step runs with
BLAS limited to one thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from threadpoolctl import ThreadpoolController

from atmo_deploy.mpc.model import NU, PredictionModel


@dataclass(frozen=True)
class SolverOptions:
    """Horizon, discretisation and QP solver.

    Attributes:
        horizon_s: look-ahead t_f (s).
        nodes: N, number of shooting intervals.
        integrator_steps: RK4 steps per shooting interval.
        qp_solver: CasADi conic plugin for the condensed QP (``daqp``, ``osqp``, ``qpoases``).
        compile_linearisation: JIT-compile the model's linearisation (see
            :class:`~atmo_deploy.mpc.model.PredictionModel`).
    """

    horizon_s: float = 2.0
    nodes: int = 20
    integrator_steps: int = 1
    qp_solver: str = "daqp"
    compile_linearisation: bool = True

    @property
    def interval_s(self) -> float:
        """Shooting interval (s)."""
        return self.horizon_s / self.nodes


@dataclass(frozen=True)
class RTIResult:
    """Outcome of one RTI step.

    Attributes:
        success: the QP solver converged and the new plan is finite and bounded.
        status: the QP solver's return status (text).
        inputs: planned inputs (N, 4), normalised.
        states: planned states (N + 1, nx).
    """

    success: bool
    status: str
    inputs: np.ndarray
    states: np.ndarray


_BLAS = ThreadpoolController()
# A plan with a state beyond this (m, rad, m/s, rad/s) has diverged: the linearisation ran
# through the Euler-angle singularity (pitch +-90 deg) or far outside its validity.
_DIVERGED = 1e3


class RTISolver:
    """Holds the warm-start trajectory and performs one SQP step per call to :meth:`step`."""

    def __init__(self, model: PredictionModel, options: SolverOptions) -> None:
        self.model = model
        self.options = options
        n = options.nodes
        self._linearised = model.linearised.map(n)
        self._qp = ca.conic("mpc_qp", options.qp_solver,
                            {"h": ca.Sparsity.dense(n * NU, n * NU), "a": ca.Sparsity(0, n * NU)},
                            {"error_on_fail": False})
        self.states = np.zeros((n + 1, model.nx))
        self.inputs = np.zeros((n, NU))

    def initialise(self, state: np.ndarray, command: np.ndarray) -> None:
        """Warm start at rest: every node at ``state`` (nx,), every input ``command`` (4,)."""
        self.states = np.tile(state, (self.options.nodes + 1, 1))
        self.inputs = np.tile(command, (self.options.nodes, 1))

    def shift(self, elapsed_s: float) -> None:
        """Move the warm start ``elapsed_s`` (s, negative counts as 0) forward in time, linear
        interpolation; the last node and input are held."""
        fraction = max(elapsed_s, 0.0) / self.options.interval_s
        whole = int(np.floor(fraction))
        part = fraction - whole
        nodes = self.options.nodes
        x_index = np.minimum(np.arange(nodes + 1) + whole, nodes)
        x_next = np.minimum(x_index + 1, nodes)
        self.states = (1 - part) * self.states[x_index] + part * self.states[x_next]
        u_index = np.minimum(np.arange(nodes) + whole, nodes - 1)
        u_next = np.minimum(u_index + 1, nodes - 1)
        self.inputs = (1 - part) * self.inputs[u_index] + part * self.inputs[u_next]

    def step(self, state: np.ndarray, reference: np.ndarray, q: np.ndarray, r: np.ndarray,
             tilts: np.ndarray) -> RTIResult:
        """One RTI step from the measured ``state`` (nx,).

        Args:
            state: current state x_0 (nx,), nx = ``model.nx``.
            reference: state references r_k (N + 1, nx).
            q: state weights per node (N + 1, nx) (the last row is the terminal weight).
            r: input weights per stage (N, 4).
            tilts: tilt parameter per node (N + 1,) (rad).

        Returns:
            The new plan; on success it also becomes the warm start, on failure the warm start
            is left as it was.
        """
        # Overflow and NaN in a diverged plan are detected in _step and reported as failure.
        with _BLAS.limit(limits=1, user_api="blas"), np.errstate(all="ignore"):
            return self._step(state, reference, q, r, tilts)

    def _step(self, state: np.ndarray, reference: np.ndarray, q: np.ndarray, r: np.ndarray,
              tilts: np.ndarray) -> RTIResult:
        n, nx = self.options.nodes, self.model.nx
        x_bar, u_bar = self.states, self.inputs
        x_next, a_all, b_all = self._linearised(x_bar[:n].T, u_bar.T, tilts[:n].reshape(1, n))
        x_next = np.asarray(x_next).T
        a_all = np.asarray(a_all).reshape(nx, n, nx).transpose(1, 0, 2)
        b_all = np.asarray(b_all).reshape(nx, n, NU).transpose(1, 0, 2)
        gaps = x_next - x_bar[1:]
        # Delta x_k = M_k w + m_k, w = stacked input steps (N * 4).
        sens = np.zeros((n + 1, nx, n * NU))
        offset = np.zeros((n + 1, nx))
        offset[0] = state - x_bar[0]
        for k in range(n):  # block lower triangular: x_{k+1} depends on u_0..u_k only
            column = k * NU
            sens[k + 1, :, :column] = a_all[k] @ sens[k, :, :column]
            sens[k + 1, :, column:column + NU] = b_all[k]
            offset[k + 1] = a_all[k] @ offset[k] + gaps[k]
        m_all = sens.reshape((n + 1) * nx, n * NU)
        q_all = q.reshape(-1)
        error = (x_bar + offset - reference).reshape(-1)
        r_all = r.reshape(-1)
        hessian = m_all.T @ (q_all[:, None] * m_all) + np.diag(r_all)
        gradient = m_all.T @ (q_all * error) + r_all * u_bar.reshape(-1)
        solution = self._qp(h=hessian, g=gradient, lbx=-u_bar.reshape(-1),
                            ubx=1.0 - u_bar.reshape(-1), lba=np.zeros(0), uba=np.zeros(0))
        stats = self._qp.stats()
        step = np.asarray(solution["x"]).ravel()
        inputs = np.clip(u_bar + step.reshape(n, NU), 0.0, 1.0)
        states = x_bar + offset + (m_all @ step).reshape(n + 1, nx)
        success = bool(stats.get("success", False)) and bool(
            np.all(np.isfinite(inputs)) and np.all(np.abs(states) < _DIVERGED))
        if success:
            self.states, self.inputs = states, inputs
        return RTIResult(success=success, status=str(stats.get("return_status", "")),
                         inputs=inputs, states=states)
