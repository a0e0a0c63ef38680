"""The ``--controller`` seam: build the controller that flies in OFFBOARD.

``rl`` is the trained policy (:class:`atmo_deploy.policy.RLController`, ONNX or TorchScript
bundle); ``mpc`` is the model-based baseline (:class:`atmo_deploy.mpc.MPCController`). Both
are imported only when chosen, so a missing optional piece fails with one clear line.
"""

from __future__ import annotations

from pathlib import Path

from atmo_deploy.control import Controller
from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import Vehicle

CONTROLLERS = ("rl", "mpc")


def make_controller(kind: str, policy: str | Path | None, vehicle: Vehicle) -> Controller:
    """The controller ``kind`` (one of :data:`CONTROLLERS`) for ``vehicle``.

    Raises:
        AtmoError: unknown kind, no policy for ``rl``, or the implementation is unavailable.
    """
    if kind == "rl":
        if policy is None:
            raise AtmoError("--controller rl needs --policy FILE (.onnx or .pt with policy.json)")
        try:
            from atmo_deploy.policy import RLController
        except ImportError as error:
            raise AtmoError(f"the RL controller is unavailable in this checkout ({error})") \
                from None
        controller = RLController(policy, vehicle=vehicle)
        if getattr(controller.policy, "backend", None) == "torchscript":
            import torch

            torch.set_num_threads(1)  # batch-1 inference: threads only contend (5 ms vs 20 us)
        return controller
    if kind == "mpc":
        try:
            from atmo_deploy.mpc import MPCController
        except ImportError as error:
            raise AtmoError(f"the MPC controller is unavailable in this checkout ({error})") \
                from None
        return MPCController(vehicle)
    raise AtmoError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLERS)}")
