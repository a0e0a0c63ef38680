"""The link survives what real links do: 20 % packet loss both ways, garbage and corrupt
frames, floods, unknown commands, and a client that vanishes and comes back."""

import math
import os
import socket
import time

import numpy as np
from hil_harness import HOLD_MODE, Client, decode_esc_status, running_emulator
from pymavlink.dialects.v20 import common as mavlink2


def _command_with_retries(client: Client, command: int, *params: float) -> int:
    """Like MAVSDK: up to 4 sends, 0.5 s apart, until an ACK arrives."""
    for _ in range(4):
        try:
            return client.command(command, *params, timeout=0.5)
        except AssertionError:
            continue
    raise AssertionError(f"command {command} never acknowledged")


def test_twenty_percent_loss_both_ways_keeps_the_link():
    with running_emulator("--telemetry-loss", "0.2", "--command-loss", "0.2", "--seed", "3",
                          speed=2.0) as hil:
        client = Client(hil.port)
        try:
            client.wait_ready()
            assert _command_with_retries(client, 400, 1.0, math.nan) == 0
            assert _command_with_retries(client, 22, *[math.nan] * 7) == 0
            client.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE
                            and m.base_mode & 128, timeout=20)
            stamps: list[int] = []
            client.run_for_vehicle_time(
                2.0, lambda m: stamps.append(m.time_usec) if m.get_type() == "ODOMETRY" else None)
            received = len(set(stamps)) / ((max(stamps) - min(stamps)) * 1e-6 * 100.0 + 1)
            assert 0.72 < received < 0.88, received  # 100 Hz stream, 80 % delivered
        finally:
            client.close()


def test_garbage_floods_unknown_commands_and_a_returning_client():
    with running_emulator(speed=2.0) as hil:
        client = Client(hil.port)
        try:
            client.wait_for("HEARTBEAT", timeout=10)
            emulator_address = hil.listen_address()
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
            good = mav.command_long_encode(1, 1, 400, 0, 1, math.nan, 0, 0, 0, 0, 0).pack(mav)
            corrupt = bytearray(good)
            corrupt[-1] ^= 0xFF  # bad CRC
            junk = [os.urandom(n) for n in (1, 7, 64, 280, 1400)]
            frames = [bytes(corrupt), good[:9], b"\xfe\x09" + os.urandom(15), *junk]
            for _ in range(300):  # a flood of garbage, corrupt and truncated frames
                for frame in frames:
                    raw.sendto(frame, emulator_address)
            raw.close()
            # still alive and correct; the corrupt ARM command was never applied. The kernel
            # drops what overflows the socket during the flood, so retry as MAVSDK does.
            assert _command_with_retries(client, 31337, 1.0) == 3  # MAV_RESULT_UNSUPPORTED
            assert client.command(512, 148) == 0  # the message itself precedes its ACK
            version = client.last.get("AUTOPILOT_VERSION") or client.wait_for("AUTOPILOT_VERSION")
            assert version.flight_sw_version == 0x010F00FF
            assert version.capabilities & 8192  # MAVLINK2
            state = client.wait_for("HEARTBEAT")
            assert not state.base_mode & 128
            position = client.wait_for("LOCAL_POSITION_NED")
            assert abs(position.z + 0.073) < 0.01  # still resting on the ground
            esc_time, rpm = decode_esc_status(client.wait_for("UNKNOWN_291"))
            assert esc_time > 0 and rpm == [0, 0, 0, 0]

            # the client vanishes (socket closed, ICMP unreachable) and comes back
            port = hil.port
            client.close()
            time.sleep(1.0)
            client = Client(port)
            first = client.wait_for("ODOMETRY", timeout=5)
            later = client.wait_for("ODOMETRY", lambda m: m.time_usec > first.time_usec + 500_000,
                                    timeout=5)
            assert later.time_usec > first.time_usec
        finally:
            client.close()
        assert hil.process.poll() is None


def test_latency_on_both_directions_and_a_telemetry_dropout_window(tmp_path):
    scenario = tmp_path / "slow_link.yaml"
    scenario.write_text("telemetry: {latency: 0.2, jitter: 0.02}\n"
                        "commands: {latency: 0.3}\n"
                        "telemetry_dropouts: [[3.0, 4.0]]\n")
    speed = 2.0
    with running_emulator("--scenario", str(scenario), speed=speed) as hil:
        client = Client(hil.port)
        try:
            client.wait_for("HEARTBEAT", timeout=10)
            started = time.monotonic()
            assert client.command(512, 148) == 0
            round_trip = (time.monotonic() - started) * speed  # in vehicle seconds
            assert 0.5 <= round_trip < 0.8, round_trip
            stamps: list[int] = []

            def record(message) -> None:
                if message.get_type() == "ODOMETRY":
                    stamps.append(message.time_usec)

            client.run_for_vehicle_time(5.0 - client.vehicle_time_us * 1e-6, record)
            times = np.array(stamps) * 1e-6
            # nothing is sent inside the window; ODOMETRY stamps lag the send time by < 10 ms
            assert not np.any((times >= 3.0) & (times < 3.99))
            assert np.any(times < 3.0) and np.any(times >= 4.0)
        finally:
            client.close()
