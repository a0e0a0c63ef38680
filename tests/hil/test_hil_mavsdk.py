"""MAVSDK 4.x, as an independent ground station, flies the emulator like a PX4 SITL vehicle."""

import time

import pytest
from hil_harness import running_emulator
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionResult
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

pytestmark = pytest.mark.realtime

SPEED = 4.0


def _wait(condition, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavsdk_discovers_arms_takes_off_holds_lands_disarms():
    with running_emulator(speed=SPEED) as hil:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert mavsdk.add_any_connection(f"udpin://0.0.0.0:{hil.port}").value == 0
            started = time.monotonic()
            system = mavsdk.first_autopilot(5.0)
            assert system is not None, "autopilot not discovered within 5 s"
            assert time.monotonic() - started < 5.0
            assert system.autopilot_type() == 1  # Autopilot.PX4
            action, telemetry = Action(system), Telemetry(system)
            assert action.set_takeoff_altitude(1.25) == ActionResult.SUCCESS
            _wait(lambda: telemetry.health().is_armable, 15.0, "estimate ready")
            home_down = telemetry.position_velocity_ned().position.down_m

            assert action.arm() == ActionResult.SUCCESS
            _wait(telemetry.armed, 5.0, "armed in HEARTBEAT")
            assert action.takeoff() == ActionResult.SUCCESS
            target_down = home_down - 1.25
            _wait(lambda: telemetry.flight_mode() == FlightMode.HOLD
                  and abs(telemetry.position_velocity_ned().position.down_m - target_down) < 0.1,
                  15.0, "take-off complete (Hold near 1.25 m)")
            assert telemetry.landed_state() == LandedState.IN_AIR

            # hold within 10 cm for 5 s of vehicle time
            start_us = telemetry.odometry().time_usec
            worst = 0.0
            while telemetry.odometry().time_usec - start_us < 5_000_000:
                position = telemetry.position_velocity_ned().position
                error = (position.north_m ** 2 + position.east_m ** 2
                         + (position.down_m - target_down) ** 2) ** 0.5
                worst = max(worst, error)
                time.sleep(0.01)
            assert worst < 0.10, f"hold error {worst:.3f} m"

            assert action.land() == ActionResult.SUCCESS
            _wait(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 15.0, "landed")
            _wait(lambda: not telemetry.armed(), 10.0, "auto-disarm after landing")
            assert abs(telemetry.position_velocity_ned().position.down_m - home_down) < 0.05
        finally:
            mavsdk.destroy()
