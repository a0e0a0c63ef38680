"""PX4 ULog input: a ULog written here byte by byte (format per the PX4 ULog spec) is parsed by
pyulog, an independent reader, and fitted like a flight MCAP."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from atmo_deploy.errors import AtmoError
from atmo_deploy.sysid.flight_fit import FlightSettings, fit_flight
from atmo_deploy.sysid.synthetic import MotorTruth, lag_at_times
from atmo_deploy.sysid.ulog_input import read_ulog
from atmo_deploy.vehicle import load_vehicle

FORMATS = {
    "actuator_motors": "uint64_t timestamp;uint64_t timestamp_sample;uint16_t reversible_flags;"
                       "uint8_t[6] _padding0;float[12] control;",
    "esc_report": "uint64_t timestamp;int32_t esc_rpm;float esc_voltage;",
    "esc_status": "uint64_t timestamp;uint8_t esc_count;uint8_t[7] _padding0;esc_report[4] esc;",
    "sensor_combined": "uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;",
}
LOGGED = ("actuator_motors", "esc_status", "sensor_combined")
PACKING = {"actuator_motors": "<QQH6x12f", "esc_status": "<QB7x" + "Qif" * 4,
           "sensor_combined": "<Q3f3f"}


def _message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path: Path, rows: list[tuple[int, str, tuple]]) -> None:
    """ULog v1: header, flag bits, formats, subscriptions, then data sorted by time (µs)."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, fields in FORMATS.items():
        out += _message(b"F", f"{name}:{fields}".encode())
    for msg_id, name in enumerate(LOGGED):
        out += _message(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
    for _, name, values in sorted(rows, key=lambda r: r[0]):
        out += _message(b"D", struct.pack("<H", LOGGED.index(name))
                        + struct.pack(PACKING[name], *values))
    path.write_bytes(bytes(out))


def _hover_ulog(path: Path, truth: MotorTruth, mass: float) -> None:
    rng = np.random.default_rng(1)
    command_t = np.arange(1.0, 21.0, 0.01)
    level = np.repeat(rng.uniform(0.3, 0.42, len(command_t) // 20 + 1), 20)[:len(command_t)]
    esc_t = np.arange(1.0, 21.0, 0.002)
    imu_t = np.arange(1.0, 21.0, 0.004)
    fraction_esc = lag_at_times(command_t + truth.delay_s, level, esc_t, truth, float(level[0]))
    fraction_imu = lag_at_times(command_t + truth.delay_s, level, imu_t, truth, float(level[0]))
    rows: list[tuple[int, str, tuple]] = []
    for t, u in zip(command_t, level, strict=True):
        us = int(np.rint(t * 1e6))
        rows.append((us, "actuator_motors", (us, us, 0, *([float(u)] * 4), *([np.nan] * 8))))
    for t, x in zip(esc_t, fraction_esc, strict=True):
        us = int(np.rint(t * 1e6))
        rpm = int(np.rint(truth.max_rpm * np.sqrt(x)))
        rows.append((us, "esc_status", (us, 4, *([us, rpm, 16.0] * 4))))
    for t, x in zip(imu_t, fraction_imu, strict=True):
        us = int(np.rint(t * 1e6))
        specific = -4 * truth.thrust_coefficient_n * x / mass
        rows.append((us, "sensor_combined", (us, 0.0, 0.0, 0.0, 0.0, 0.0, specific)))
    write_ulog(path, rows)


def test_ulog_flight_fit(tmp_path: Path) -> None:
    vehicle = load_vehicle(None)
    truth = MotorTruth.from_vehicle(vehicle, delay_s=0.016)
    path = tmp_path / "flight.ulg"
    _hover_ulog(path, truth, vehicle.total_mass)
    log = read_ulog(path)
    assert log.arrays("/fmu/out/esc_status", "esc.esc_rpm").shape == (10000, 4)
    assert log.arrays("/fmu/out/actuator_motors", "control").shape == (2000, 12)
    fit = fit_flight(log, path.name, FlightSettings(vehicle, truth.thr_mdl_fac, 0))
    result = {e.name: e for e in fit.estimates}
    assert result["T_m"].value == pytest.approx(0.15, rel=0.05)
    assert abs(result["latency"].value - 0.016) <= 0.002
    assert result["c_T"].value == pytest.approx(truth.thrust_coefficient_n, rel=0.02)
    assert result["observation_latency"].value is None  # no vehicle_odometry logged


def test_ulog_garbage_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.ulg"
    path.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(8) + b"\xff" * 64)
    with pytest.raises(AtmoError) as info:
        read_ulog(path)
    assert "\n" not in str(info.value) and "broken.ulg" in str(info.value)
