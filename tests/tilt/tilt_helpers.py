"""The emulated RoboClaw on a pty driving a kinematic arm, for driver tests that need no
flight (the flights use the whole emulator)."""

from __future__ import annotations

import bisect
import math
import time

from atmo_deploy.hil.devices.roboclaw import EmulatedRoboClaw, KinematicArm, RoboClawFaults
from atmo_deploy.vehicle import default_vehicle

VEHICLE = default_vehicle()


class BenchArm:
    """:class:`KinematicArm` as a context manager; ``stops`` collects (wall time, line) of
    every motor stop the controller printed."""

    def __init__(self, tilt_rad: float = 0.3, faults: RoboClawFaults | None = None,
                 homed: bool = True, baud: int = 115200) -> None:
        tilt = VEHICLE.tilt
        self.stops: list[tuple[float, str]] = []
        self.device = EmulatedRoboClaw(tilt.encoder_map, (tilt.min_angle, tilt.max_angle),
                                       baud=baud, faults=faults, homed=homed,
                                       say=lambda line: self.stops.append(
                                           (time.perf_counter(), line)))
        self.arm = KinematicArm(self.device, tilt.rate_limit, tilt_rad)

    @property
    def path(self) -> str:
        """The pty the driver opens."""
        return self.device.path

    @property
    def angle_rad(self) -> float:
        """The arm's true tilt now (rad)."""
        return self.arm.angle_rad

    def __enter__(self) -> BenchArm:
        self.arm.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.arm.close()

    def truth_at(self, wall_s: float) -> float:
        """The true tilt (rad) at wall time ``wall_s``: the arm holds each step's angle until
        its next step, so this is the last step at or before ``wall_s`` (a reading stamped
        just before a step cannot hold that step's angle)."""
        history = self.arm.history
        index = bisect.bisect_right(history, wall_s, key=lambda sample: sample[0])
        return history[max(index - 1, 0)][1]


def degrees(angle_rad: float) -> float:
    """rad -> deg."""
    return math.degrees(angle_rad)
