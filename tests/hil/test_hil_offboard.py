"""pymavlink client: offboard with direct actuator setpoints, open-loop trim hover, and the
offboard-loss failsafe, against the real emulator process over UDP."""

import math

import pytest
from hil_harness import HOLD_MODE, OFFBOARD_MODE, Client, running_emulator

from atmo_deploy.vehicle import load_model, load_vehicle, static_hover_trim

pytestmark = pytest.mark.realtime

SPEED = 2.0
LOSS_TIMEOUT_S = 0.5
MAV_PARAM_TYPE_REAL32 = 9


def _take_off(client: Client) -> None:
    client.wait_ready()
    assert client.command(400, 1.0, math.nan) == 0
    assert client.command(22, *[math.nan] * 7) == 0
    client.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE
                    and m.base_mode & 128, timeout=20)
    client.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, timeout=10)


def test_offboard_trim_hover_and_loss_failsafe():
    trim = [float(u) for u in static_hover_trim(load_model(load_vehicle(None)), 0.0)]
    with running_emulator(speed=SPEED) as hil:
        client = Client(hil.port)
        try:
            client.wait_for("HEARTBEAT", timeout=10)
            # parameters, PX4 encoding: the offboard-loss timeout is a REAL32
            client.link.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", LOSS_TIMEOUT_S,
                                           MAV_PARAM_TYPE_REAL32)
            echo = client.wait_for("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
            assert echo.param_value == LOSS_TIMEOUT_S
            # 20 Hz heartbeats (vehicle time) so that mode changes are seen to 50 ms
            assert client.command(511, 0, 50_000) == 0
            _take_off(client)

            # Offboard is refused without a setpoint stream
            assert client.command(176, 129, 6, 0) == 2
            assert any("no setpoint stream" in t for t in client.texts)

            # stream the trim at 50 Hz of vehicle time for 1.2 s while in Hold
            next_send = [0]

            def stream(message) -> None:
                if message.get_type() == "ODOMETRY" and message.time_usec >= next_send[0]:
                    client.send_actuators(trim)
                    next_send[0] = message.time_usec + 20_000

            client.run_for_vehicle_time(1.2, stream)
            assert client.command(176, 129, 6, 0) == 0
            beat = client.wait_for("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD_MODE)
            assert beat.base_mode & 128

            # open-loop hover with the trim: the vehicle stays up and near level for 0.6 s
            start = client.wait_for("LOCAL_POSITION_NED")
            client.run_for_vehicle_time(0.6, stream)
            end = client.last["LOCAL_POSITION_NED"]
            assert abs(end.z - start.z) < 0.10, (start.z, end.z)
            attitude = client.last["ATTITUDE_QUATERNION"]
            tilt = 2 * math.degrees(math.acos(min(1.0, math.hypot(attitude.q1, attitude.q4))))
            assert tilt < 10.0
            outputs = client.wait_for("ACTUATOR_OUTPUT_STATUS")
            assert [round(u, 4) for u in outputs.actuator[:4]] == [round(u, 4) for u in trim]

            # stop streaming: Hold within COM_OF_LOSS_T (+ one 50 ms heartbeat, one step)
            stopped_us = client.vehicle_time_us
            beat = client.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE)
            elapsed = (client.vehicle_time_us - stopped_us) * 1e-6
            assert LOSS_TIMEOUT_S - 0.03 <= elapsed <= LOSS_TIMEOUT_S + 0.15, elapsed
            assert beat.base_mode & 128  # still armed, flying in Hold
            assert any("Failsafe: offboard lost" in t for t in client.texts)
            client.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2)
        finally:
            client.close()
