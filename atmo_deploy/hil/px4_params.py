"""The PX4 parameters the emulator uses, with PX4's PARAM_VALUE encoding.

PX4 sends ``MAV_PARAM_TYPE_INT32`` values bytewise inside the float ``param_value`` field;
``MAV_PARAM_TYPE_REAL32`` values are plain floats.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (at most 16 characters), MAVLink type, default and description."""

    name: str
    param_type: int
    default: float
    description: str


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", MAV_PARAM_TYPE_REAL32, 1.25, "take-off height above home (m)"),
    ParamSpec("COM_OF_LOSS_T", MAV_PARAM_TYPE_REAL32, 1.0, "offboard-loss timeout (s)"),
    ParamSpec("COM_OBL_RC_ACT", MAV_PARAM_TYPE_INT32, 5,
              "offboard-loss action: 0,1,2,5 Hold; 3,4 Land; 6,7 disarm"),
    ParamSpec("COM_DISARM_LAND", MAV_PARAM_TYPE_REAL32, 2.0,
              "disarm this long after landing (s); <= 0 never"),
    ParamSpec("MPC_TKO_SPEED", MAV_PARAM_TYPE_REAL32, 1.0, "take-off climb speed (m/s)"),
    ParamSpec("MPC_LAND_SPEED", MAV_PARAM_TYPE_REAL32, 0.5, "landing descent speed (m/s)"),
    ParamSpec("MPC_XY_VEL_MAX", MAV_PARAM_TYPE_REAL32, 1.0, "horizontal speed limit (m/s)"),
)


def encode_param_value(value: float, param_type: int) -> float:
    """The float that PARAM_VALUE carries for ``value`` (PX4 bytewise int32 encoding)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(wire: float, param_type: int) -> float:
    """The value a PARAM_SET's float ``param_value`` stands for (inverse of the encoding)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamStore:
    """Current values of :data:`PARAM_SPECS`, addressed by name or index."""

    def __init__(self) -> None:
        self._specs = {spec.name: spec for spec in PARAM_SPECS}
        self._values = {spec.name: float(spec.default) for spec in PARAM_SPECS}
        self._order = [spec.name for spec in PARAM_SPECS]

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self._order)

    def spec(self, name: str) -> ParamSpec | None:
        """The spec of ``name``, or None for an unknown parameter."""
        return self._specs.get(name)

    def name_at(self, index: int) -> str | None:
        """Name of the parameter at ``index``, or None when out of range."""
        return self._order[index] if 0 <= index < len(self._order) else None

    def index_of(self, name: str) -> int:
        """Index of ``name`` in the list (PARAM_VALUE ``param_index``)."""
        return self._order.index(name)

    def set_from_wire(self, name: str, wire: float, param_type: int) -> bool:
        """Apply a PARAM_SET; returns False (value unchanged) for a wrong type or non-finite."""
        spec = self._specs.get(name)
        if spec is None or param_type != spec.param_type:
            return False
        value = decode_param_value(wire, param_type)
        if not math.isfinite(value):
            return False
        self._values[name] = value
        return True

    def set(self, name: str, value: float) -> None:
        """Set ``name`` directly (from the scenario or the CLI)."""
        if name not in self._specs:
            raise KeyError(name)
        self._values[name] = float(value)
