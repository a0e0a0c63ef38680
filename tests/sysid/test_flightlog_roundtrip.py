"""Flight-log MCAP: our writer, our reader, and independent tools (rosbags, mcap + mcap_ros2)."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic

from atmo_deploy.errors import AtmoError
from atmo_deploy.flightlog import (
    TOPICS,
    FlightLogWriter,
    packaged_schema_text,
    read_flight_log,
)

MOTORS = "px4_msgs/msg/ActuatorMotors"
ESC = "px4_msgs/msg/EscStatus"
ODOM = "px4_msgs/msg/VehicleOdometry"


def _write_sample(path: Path, n: int = 50) -> None:
    with FlightLogWriter(path, flush_interval_s=0.5) as log:
        for i in range(n):
            t_us = 1_000_000 + 10_000 * i
            log.write(TOPICS.actuator_motors_in, MOTORS,
                      {"timestamp": t_us, "timestamp_sample": t_us - 500,
                       "control": [0.1 * (i % 10), 0.2, 0.3, 0.4] + [math.nan] * 8},
                      t_us * 1000 + 250_000)
            log.write(TOPICS.esc_status, ESC,
                      {"timestamp": t_us, "esc_count": 4,
                       "esc": [{"esc_rpm": 4000 + 10 * i + k, "esc_voltage": 22.2}
                               for k in range(4)] + [{}] * 8},
                      t_us * 1000 + 300_000)
        log.write(TOPICS.policy, "atmo_msgs/msg/PolicyStep",
                  {"timestamp": 7, "layout": "atmo-obs/1", "observation": [1.5, -2.0, 3.25],
                   "action": [0.5]}, 2_000_000_000)
        log.write(TOPICS.events, "atmo_msgs/msg/FlightEvent",
                  {"timestamp": 8, "kind": "mode", "detail": "offboard → hover"}, 2_000_000_001)


def test_round_trip_values_types_and_order(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write_sample(path)
    log = read_flight_log(path)
    assert log.topics == sorted([TOPICS.actuator_motors_in, TOPICS.esc_status, TOPICS.policy,
                                 TOPICS.events])
    assert log.msgtype(TOPICS.esc_status) == ESC
    control = log.arrays(TOPICS.actuator_motors_in, "control")
    assert control.shape == (50, 12) and control.dtype == np.float32
    assert control[3, 0] == pytest.approx(0.3) and np.isnan(control[0, 4:]).all()
    rpm = log.arrays(TOPICS.esc_status, "esc.esc_rpm")
    assert rpm.shape == (50, 12)
    assert rpm[10, :4].tolist() == [4100, 4101, 4102, 4103] and rpm[10, 4:].tolist() == [0] * 8
    assert log.arrays(TOPICS.esc_status, "esc_count").tolist() == [4] * 50
    timestamps = log.arrays(TOPICS.actuator_motors_in, "timestamp")
    log_times = log.arrays(TOPICS.actuator_motors_in, "log_time")
    assert timestamps.dtype == np.uint64 and timestamps[1] == 1_010_000
    assert (log_times - timestamps.astype(np.int64) * 1000 == 250_000).all()
    (t_policy, policy), = log.messages(TOPICS.policy)
    assert t_policy == 2_000_000_000
    assert policy == {"timestamp": 7, "layout": "atmo-obs/1",
                      "observation": [1.5, -2.0, 3.25], "action": [0.5]}
    assert log.messages(TOPICS.events)[0][1]["detail"] == "offboard → hover"
    assert log.arrays(TOPICS.policy, "observation").tolist() == [[1.5, -2.0, 3.25]]
    assert log.warnings == []


def test_actuator_motors_cdr_layout_matches_reference(tmp_path: Path) -> None:
    """sysid.md §3.2: 72 bytes; timestamp u64 @4, timestamp_sample @12, control f32[12] @24."""
    path = tmp_path / "one.mcap"
    with FlightLogWriter(path) as log:
        log.write(TOPICS.actuator_motors_in, MOTORS,
                  {"timestamp": 123456789, "timestamp_sample": 42, "reversible_flags": 3,
                   "control": [float(k) for k in range(12)]}, 1)
    from mcap.reader import make_reader
    with open(path, "rb") as handle:
        (_, _, message), = make_reader(handle).iter_messages()
    data = message.data
    assert len(data) == 72 and data[:4] == b"\x00\x01\x00\x00"
    assert struct.unpack_from("<QQH", data, 4) == (123456789, 42, 3)
    assert struct.unpack_from("<12f", data, 24) == tuple(float(k) for k in range(12))


def test_rosbags_reads_our_file(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    path = tmp_path / "flight.mcap"
    _write_sample(path)
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types[TOPICS.esc_status] == ESC
        qos = next(c for c in reader.connections if c.topic == TOPICS.esc_status)
        assert qos.ext.offered_qos_profiles[0].depth == 10
        rpms, observations = [], []
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == TOPICS.esc_status:
                rpms.append(message.esc[2].esc_rpm)
            elif connection.topic == TOPICS.policy:
                observations.append(message.observation.tolist())
    assert rpms[:3] == [4002, 4012, 4022]
    assert observations == [[1.5, -2.0, 3.25]]


def _ros2_recorder_file(path: Path, topic: str) -> None:
    """A file as a ROS 2 recorder writes it: low-level mcap writer, ros2msg schema, CDR."""
    text = packaged_schema_text(ESC)
    encode = serialize_dynamic(ESC, text)[ESC]
    with open(path, "wb") as handle:
        writer = Writer(handle, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="rosbag2 fixture")
        schema_id = writer.register_schema(ESC, SchemaEncoding.ROS2, text.encode())
        channel_id = writer.register_channel(topic, MessageEncoding.CDR, schema_id,
                                             {"offered_qos_profiles": "[]"})
        for i in range(20):
            esc = [{"timestamp": 0, "esc_errorcount": 0, "esc_rpm": 100 * i + k,
                    "esc_voltage": 0.0, "esc_current": 0.0, "esc_temperature": 0.0,
                    "motor_temperature": 0, "esc_state": 0, "actuator_function": 101 + k,
                    "failures": 0, "esc_power": 0} for k in range(12)]
            message = {"timestamp": 5000 * i, "counter": i, "esc_count": 4,
                       "esc_connectiontype": 5, "esc_online_flags": 15, "esc_armed_flags": 15,
                       "esc": esc}
            writer.add_message(channel_id, log_time=5_000_000 * i, data=encode(message),
                               publish_time=5_000_000 * i, sequence=i)
        writer.finish()


def test_reads_file_of_low_level_mcap_writer_with_version_suffix(tmp_path: Path) -> None:
    path = tmp_path / "recorded.mcap"
    _ros2_recorder_file(path, "/fmu/out/esc_status_v1")
    log = read_flight_log(path)
    assert log.topics == ["/fmu/out/esc_status_v1"]
    rpm = log.arrays(TOPICS.esc_status, "esc.esc_rpm")
    assert rpm[7, :4].tolist() == [700, 701, 702, 703]
    assert log.arrays(TOPICS.esc_status, "esc.actuator_function")[0, 11] == 112
    assert log.messages(TOPICS.esc_status)[3][1]["esc"][1]["esc_rpm"] == 301


def test_reads_rosbag2_directory_written_by_rosbags(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as BagWriter
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(packaged_schema_text(MOTORS), MOTORS))
    motors_type = store.types[MOTORS]
    bag = tmp_path / "bag"
    with BagWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(TOPICS.actuator_motors_out, MOTORS, typestore=store)
        for i in range(10):
            control = np.full(12, np.nan, dtype=np.float32)
            control[:4] = 0.05 * i
            message = motors_type(timestamp=i, timestamp_sample=i, reversible_flags=0,
                                  control=control)
            writer.write(connection, 1000 * i, store.serialize_cdr(message, MOTORS))
    log = read_flight_log(bag)
    assert log.arrays(TOPICS.actuator_motors_out, "control")[9, 3] == pytest.approx(0.45)
    assert log.arrays(TOPICS.actuator_motors_out, "log_time").tolist() == [
        1000 * i for i in range(10)]


KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from atmo_deploy.flightlog import TOPICS, FlightLogWriter
    log = FlightLogWriter(sys.argv[1], flush_interval_s=0.1)
    i = 0
    while True:
        log.write(TOPICS.tilt_angle, "atmo_msgs/msg/TiltAngle",
                  {"timestamp": i, "timestamp_sample": i, "angle": 0.001 * i}, i * 1000)
        i += 1
        if i == 200:
            print("ready", flush=True)
        time.sleep(0.0005)
""")


def test_killed_writer_leaves_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    process = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)],
                               stdout=subprocess.PIPE, env=env, text=True)
    try:
        assert process.stdout is not None and process.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    log = read_flight_log(path)
    angle = log.arrays(TOPICS.tilt_angle, "angle")
    assert len(angle) >= 200
    np.testing.assert_allclose(angle, 0.001 * np.arange(len(angle)), rtol=1e-6)
    assert any("without a footer" in w for w in log.warnings)


@pytest.mark.parametrize("content", [b"", b"hello,world\n1,2\n", b"\x89MCAP0\r\n\x01\x02"])
def test_garbage_gives_one_line_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(AtmoError) as info:
        read_flight_log(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_corrupt_chunk_gives_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write_sample(path, n=5)
    from mcap.reader import make_reader
    with open(path, "rb") as handle:
        chunk = make_reader(handle).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    start = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[start: start + 16] = bytes(16)
    path.write_bytes(bytes(data))
    with pytest.raises(AtmoError, match="is corrupt") as info:
        read_flight_log(path)
    assert "\n" not in str(info.value)
    path.write_bytes(bytes(data[: chunk.chunk_start_offset + 40]))
    with pytest.raises(AtmoError, match="truncated or corrupt before any complete message"):
        read_flight_log(path)


def test_missing_file_and_bad_fields(tmp_path: Path) -> None:
    with pytest.raises(AtmoError, match="does not exist"):
        read_flight_log(tmp_path / "nope.mcap")
    with FlightLogWriter(tmp_path / "x.mcap") as log:
        with pytest.raises(AtmoError, match="no field"):
            log.write(TOPICS.tilt_angle, "atmo_msgs/msg/TiltAngle", {"angel": 1.0}, 0)
        with pytest.raises(AtmoError, match="needs 12 values"):
            log.write(TOPICS.actuator_motors_in, MOTORS, {"control": [0.5] * 4}, 0)
        with pytest.raises(AtmoError, match="unknown message type"):
            log.write("/x", "px4_msgs/msg/Nope", {}, 0)
        log.write(TOPICS.tilt_angle, "atmo_msgs/msg/TiltAngle", {"angle": 1.0}, 0)
        with pytest.raises(AtmoError, match="already carries"):
            log.write(TOPICS.tilt_angle, "atmo_msgs/msg/TiltCommand", {}, 0)
    assert read_flight_log(tmp_path / "x.mcap").arrays(TOPICS.tilt_angle, "angle").tolist() == [
        1.0]


def test_schema_text_is_ros2msg_with_dependency_block() -> None:
    """rosbag2 message_definition_encoding: top-level text, 80 '=', 'MSG: pkg/msg/Type', text."""
    text = packaged_schema_text(ESC)
    top, dependency = text.split("=" * 80 + "\n")
    assert top.startswith("uint64 timestamp # [us] Time since system start")
    assert "EscReport[12] esc" in top
    assert dependency.startswith("MSG: px4_msgs/msg/EscReport\nuint64 timestamp")
    assert text.count("=" * 80) == 1
    assert packaged_schema_text(MOTORS).count("MSG:") == 0


def test_open_writer_flushes_within_the_interval(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    log = FlightLogWriter(path, flush_interval_s=0.2)
    try:
        log.write(TOPICS.tilt_command, "atmo_msgs/msg/TiltCommand", {"rate": 0.5}, 10)
        time.sleep(0.6)
        reading = read_flight_log(path)  # the writer is still open: no footer yet
        assert reading.arrays(TOPICS.tilt_command, "rate").tolist() == [0.5]
        assert any("without a footer" in w for w in reading.warnings)
    finally:
        log.close()
    assert read_flight_log(path).warnings == []
