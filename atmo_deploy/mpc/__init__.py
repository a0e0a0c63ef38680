"""The model-based baseline: the paper's nonlinear MPC for morpho-transition (issue 7).

``MPCController(vehicle)`` implements :class:`atmo_deploy.control.Controller`; see
``docs/mpc.md`` for the formulation and where it departs from the paper.
"""

from atmo_deploy.mpc.controller import MPCConfig, MPCController, mpc_state
from atmo_deploy.mpc.cost import BlendedCost, CostWeights
from atmo_deploy.mpc.model import PredictionModel
from atmo_deploy.mpc.reference import ReferenceConfig
from atmo_deploy.mpc.solver import SolverOptions

__all__ = [
    "BlendedCost",
    "CostWeights",
    "MPCConfig",
    "MPCController",
    "PredictionModel",
    "ReferenceConfig",
    "SolverOptions",
    "mpc_state",
]
