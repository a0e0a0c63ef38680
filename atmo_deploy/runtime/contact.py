"""Wheel and base contact inferred from the estimate: height, attitude and tilt.

The companion computer has no contact sensor. Placing the vehicle's own MuJoCo model at the
estimated pose and tilt gives the clearance of each wheel and of the base box above the
ground; a clearance below :data:`CONTACT_TOLERANCE_M` counts as contact (the estimate's noise
is a few mm), and so does a wheel within :data:`RESTING_CLEARANCE_M` while the vertical speed
is below :data:`RESTING_SPEED_M_S` (resting on the ground with a biased estimate). This
feeds :class:`atmo_deploy.landing.TouchdownTracker`, the one definition of touchdown and
success.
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
#: A wheel this close (m) to the ground while the vertical speed is below
#: :data:`RESTING_SPEED_M_S` counts as resting on it (an estimate biased a few cm high).
RESTING_CLEARANCE_M = 0.05
RESTING_SPEED_M_S = 0.1
_FAR_M = 10.0


@dataclass(frozen=True)
class Clearance:
    """Ground clearance (m) of the lowest wheel and of the base box, and the vertical speed
    (m/s, ENU z) of the estimate they come from."""

    wheel_m: float
    base_m: float
    vertical_speed_m_s: float = 0.0

    @property
    def wheel_contact(self) -> bool:
        """A wheel touches (within the tolerance), or rests on the ground (close and still)."""
        resting = (self.wheel_m <= RESTING_CLEARANCE_M
                   and abs(self.vertical_speed_m_s) <= RESTING_SPEED_M_S)
        return self.wheel_m <= CONTACT_TOLERANCE_M or resting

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
        return Clearance(wheel_m=wheel, base_m=self._distance(self._base),
                         vertical_speed_m_s=float(state.velocity_enu[2]))

    def _distance(self, geom: int) -> float:
        fromto = np.zeros(6)
        return float(mujoco.mj_geomDistance(self._model, self._data, geom, self._ground,
                                            _FAR_M, fromto))
