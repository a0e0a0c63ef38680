"""PX4 flight modes, their HEARTBEAT ``custom_mode`` encoding and MAVLink landed states.

``custom_mode`` bits 16-23 hold the main mode and bits 24-31 the sub mode
(PX4 ``src/modules/commander/px4_custom_mode.h``).
"""

from __future__ import annotations

from enum import Enum

MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_OFFBOARD = 6
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_LAND = 6


class FlightMode(Enum):
    """The PX4 modes the emulator flies; the value is ``(main mode, sub mode)``."""

    POSCTL = (MAIN_POSCTL, 0)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """PX4 ``custom_mode`` of this mode as HEARTBEAT reports it."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def is_auto(self) -> bool:
        """True for the AUTO.* modes (HEARTBEAT sets MAV_MODE_FLAG_AUTO_ENABLED)."""
        return self.value[0] == MAIN_AUTO

    @property
    def label(self) -> str:
        """Human-readable PX4 name, e.g. ``AUTO.LOITER``."""
        return _LABELS[self]


_LABELS = {
    FlightMode.POSCTL: "POSCTL",
    FlightMode.TAKEOFF: "AUTO.TAKEOFF",
    FlightMode.HOLD: "AUTO.LOITER",
    FlightMode.LAND: "AUTO.LAND",
    FlightMode.OFFBOARD: "OFFBOARD",
}


def mode_from_command(main_mode: float, sub_mode: float) -> FlightMode | None:
    """The mode DO_SET_MODE (param2 main, param3 sub) asks for, or None if not flown here."""
    try:
        main, sub = int(main_mode), int(sub_mode)
    except (TypeError, ValueError, OverflowError):
        return None
    if main in (MAIN_POSCTL, MAIN_OFFBOARD):
        sub = 0
    for mode in FlightMode:
        if mode.value == (main, sub):
            return mode
    return None


class LandedState(Enum):
    """MAVLink MAV_LANDED_STATE values reported in EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4
