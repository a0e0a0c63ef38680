"""Wheel and base contact inferred from the estimate: height, attitude and tilt.

The companion computer has no contact sensor. Placing the vehicle's own MuJoCo model at the
estimated pose and tilt gives the clearance of each wheel and of the base box above the
ground; a clearance below :data:`CONTACT_TOLERANCE_M` counts as contact (the estimate's noise
is a few mm). This feeds :class:`atmo_deploy.landing.TouchdownTracker`, the one definition of
touchdown and success.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from atmo_deploy.control import VehicleState
from atmo_deploy.vehicle import ModelIndex, Vehicle, load_model, set_base_pose
from atmo_deploy.vehicle.mjcf import BASE_GEOM, GROUND_GEOM, WHEEL_GEOMS

#: Clearance (m) below which a wheel or the base counts as touching the ground.
CONTACT_TOLERANCE_M = 0.02
_FAR_M = 10.0


@dataclass(frozen=True)
class Clearance:
    """Ground clearance (m) of the lowest wheel and of the base box."""

    wheel_m: float
    base_m: float

    @property
    def wheel_contact(self) -> bool:
        """A wheel touches (within the tolerance)."""
        return self.wheel_m <= CONTACT_TOLERANCE_M

    @property
    def base_contact(self) -> bool:
        """The base box touches (within the tolerance)."""
        return self.base_m <= CONTACT_TOLERANCE_M


class ContactEstimator:
    """Clearance of wheels and base for a :class:`VehicleState`, from the vehicle's model."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._model = load_model(vehicle)
        self._data = mujoco.MjData(self._model)
        self._index = ModelIndex.of(self._model)
        geom = mujoco.mjtObj.mjOBJ_GEOM
        self._ground = mujoco.mj_name2id(self._model, geom, GROUND_GEOM)
        self._wheels = [mujoco.mj_name2id(self._model, geom, n) for n in WHEEL_GEOMS]
        self._base = mujoco.mj_name2id(self._model, geom, BASE_GEOM)

    def clearance(self, state: VehicleState) -> Clearance:
        """Clearances (m, negative = penetration) at the estimated pose and tilt."""
        data = self._data
        set_base_pose(data, self._index, state.position_enu, state.quat_enu_flu)
        for adr in self._index.tilt_qpos:
            data.qpos[adr] = state.tilt_rad
        mujoco.mj_kinematics(self._model, data)
        wheel = min(self._distance(g) for g in self._wheels)
        return Clearance(wheel_m=wheel, base_m=self._distance(self._base))

    def _distance(self, geom: int) -> float:
        fromto = np.zeros(6)
        return float(mujoco.mj_geomDistance(self._model, self._data, geom, self._ground,
                                            _FAR_M, fromto))
