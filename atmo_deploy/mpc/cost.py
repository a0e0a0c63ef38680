"""The paper's blended cost: L = alpha L_flight + (1 - alpha) L_near_ground.

Both costs are linear least squares on the state and the input (acados ``LINEAR_LS`` in the
released code): ``L_i = |x - x_ref|^2_Q_i + |u - u_ref|^2_R_i`` with diagonal Q_i,
R_i = rho_i w_u,i I and u_ref = 0, as in the released simulation MPC (atmo-robot.md section 7).
The blend is ``alpha = f_z(height) cos(tilt)``, where f_z ramps from 1 at the transition height
z* down to 0 at the ground height z_g. A convex combination of two quadratics with the same
references is one quadratic, so each stage sees the weights returned by :func:`stage_weights`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from atmo_deploy.mpc.model import NU


@dataclass(frozen=True)
class CostWeights:
    """One quadratic stage cost L_i.

    Attributes:
        state: diagonal of Q in state order (x, y, z, psi, theta, phi_roll, vx, vy, vz, wx, wy,
            wz); units 1/m^2, 1/rad^2, s^2/m^2, s^2/rad^2.
        input_weight: w_u, weight of each normalised motor command.
        input_scale: rho; R = rho w_u I.
    """

    state: tuple[float, ...]
    input_weight: float
    input_scale: float

    @property
    def q(self) -> np.ndarray:
        """Diagonal of Q (12,)."""
        return np.asarray(self.state, dtype=float)

    @property
    def r(self) -> float:
        """Weight of each motor command, rho w_u."""
        return self.input_scale * self.input_weight


# Weight sets of the released code (atmo-robot.md section 7).
SIM_FLIGHT = CostWeights(
    state=(10.0, 10.0, 20.0, 0.1, 0.1, 10.0, 1.0, 1.0, 2.0, 3.0, 5.0, 1.5),
    input_weight=1.0, input_scale=0.1)
"""Simulation flight cost (position tracking)."""
HARDWARE_FLIGHT = CostWeights(
    state=(1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 10.0, 10.0, 20.0, 3.0, 5.0, 1.5),
    input_weight=1.0, input_scale=0.1)
"""Hardware flight cost (velocity tracking)."""
SIM_NEAR_GROUND = CostWeights(
    state=(0.0,) * 9 + (3.0, 5.0, 1.5), input_weight=1.0, input_scale=3.0)
"""Simulation near-ground cost: rates only and a heavy thrust penalty (the thrust cut)."""
HARDWARE_NEAR_GROUND = CostWeights(
    state=(0.0,) * 9 + (3.0, 5.0, 1.5), input_weight=1.0, input_scale=0.1)
"""Hardware near-ground cost."""


@dataclass(frozen=True)
class BlendedCost:
    """The blended cost and its blending function.

    Attributes:
        flight: L_1, the flight cost.
        near_ground: L_2, the near-ground (transition) cost.
        transition_height_m: |z*|, height of the base COM above the goal (m) below which the
            near-ground cost fades in (0.403 m in the released code).
        ground_height_m: |z_g|, height (m) at which the flight cost is gone (0.127 m: the base
            on the ground at tilt 0 in the released code's mocap frame).
        terminal_scale: gamma, W_e = gamma Q of the last stage.
    """

    flight: CostWeights = field(default_factory=lambda: SIM_FLIGHT)
    near_ground: CostWeights = field(default_factory=lambda: SIM_NEAR_GROUND)
    transition_height_m: float = 0.403
    ground_height_m: float = 0.127
    terminal_scale: float = 1.0


def height_factor(cost: BlendedCost, height_m: np.ndarray | float) -> np.ndarray:
    """f_z: 1 above the transition height, 0 below the ground height, linear between."""
    span = cost.transition_height_m - cost.ground_height_m
    return np.clip((np.asarray(height_m, dtype=float) - cost.ground_height_m) / span, 0.0, 1.0)


def blend(cost: BlendedCost, height_m: np.ndarray | float,
          tilt_rad: np.ndarray | float) -> np.ndarray:
    """alpha = f_z(height) cos(tilt), in [0, 1]."""
    return height_factor(cost, height_m) * np.clip(np.cos(tilt_rad), 0.0, 1.0)


def stage_weights(cost: BlendedCost, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-node weights of the blended cost.

    Args:
        cost: the cost definition.
        alpha: blend per node (K,).

    Returns:
        (q, r): state weights (K, 12) and input weights (K, 4) such that
        ``alpha L_1 + (1 - alpha) L_2 = |x - x_ref|^2_q + |u|^2_r``.
    """
    a = np.asarray(alpha, dtype=float)[:, None]
    q = a * cost.flight.q + (1.0 - a) * cost.near_ground.q
    r = np.repeat(a * cost.flight.r + (1.0 - a) * cost.near_ground.r, NU, axis=1)
    return q, r
