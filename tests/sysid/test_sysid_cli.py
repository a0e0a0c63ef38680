"""`atmo-sysid` as a real subprocess: outputs, exit codes, nothing half-written on bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from atmo_deploy.sysid.randomization import load_randomization
from atmo_deploy.vehicle import load_vehicle

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "logs" / "thrust_stand.csv"
REQUIRED = ("c_T", "c_M", "thr_mdl_fac", "T_m", "T_m_rise", "T_m_fall", "latency")


def _run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MPLBACKEND="Agg", MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "atmo_deploy.sysid.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or REPO, env=env, timeout=300)


def test_fit_sample_log_writes_all_outputs(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = _run("fit", SAMPLE, "-o", out)
    assert result.returncode == 0, result.stderr
    assert "c_T" in result.stdout and "95 % interval" in result.stdout
    document = json.loads((out / "sysid.json").read_text())
    for name in REQUIRED:
        entry = document["parameters"][name]
        assert {"value", "ci95", "unit", "method", "n"} <= set(entry)
    c_t = document["parameters"]["c_T"]
    # logs/thrust_stand.csv was generated with the ATMO defaults: c_T 28.15 N, c_M 0.018 m
    assert c_t["value"] == pytest.approx(28.15, rel=0.02) and c_t["r2"] > 0.99
    assert document["parameters"]["c_M"]["value"] == pytest.approx(0.018, rel=0.02)
    assert document["parameters"]["T_m"]["value"] == pytest.approx(0.15, rel=0.05)
    assert document["parameters"]["observation_latency"]["value"] is None
    assert "flight log" in document["parameters"]["observation_latency"]["reason"]
    vehicle = load_vehicle(out / "vehicle.yaml")
    assert vehicle.rotors.thrust_coefficient[0] == pytest.approx(c_t["value"], rel=1e-5)
    assert vehicle.rotors.time_constant == pytest.approx(
        document["parameters"]["T_m"]["value"], rel=1e-5)
    # a stand alone measures the motor's dead time, not the loop: the base 20 ms is kept
    assert vehicle.delays.observation_delay == pytest.approx(0.02)
    assert "kept from the base vehicle" in document["vehicle_yaml"][0]
    assert vehicle.total_mass == pytest.approx(load_vehicle(None).total_mass)
    ranges = load_randomization(out / "randomization.yaml")
    assert ranges["thrust_coefficient"].low < c_t["value"] < ranges["thrust_coefficient"].high
    assert ranges["tilt_rate_limit"].rule.startswith("no data")
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"thrust_curve_thrust_stand.png", "torque_vs_thrust_thrust_stand.png",
            "step_response_thrust_stand.png", "latency_fit_thrust_stand.png"} <= set(pngs)
    assert not list(tmp_path.glob(".out-*"))  # staging folder cleaned up


def test_fit_stand_and_flight_together(tmp_path: Path) -> None:
    flight = tmp_path / "flight.mcap"
    assert _run("simulate-flight", flight, "--duration", "15", "--seed", "4").returncode == 0
    from rosbags.highlevel import AnyReader  # an independent reader of the generated log

    with AnyReader([flight]) as reader:
        esc = [c for c in reader.connections if c.topic == "/fmu/out/esc_status"]
        first = next(reader.messages(connections=esc))
        assert reader.deserialize(first[2], esc[0].msgtype).esc[0].esc_rpm > 1000
        assert {c.msgtype for c in reader.connections} >= {"px4_msgs/msg/ActuatorMotors",
                                                           "px4_msgs/msg/SensorCombined"}
    out = tmp_path / "out"
    result = _run("fit", SAMPLE, flight, "-o", out, "--no-plots")
    assert result.returncode == 0, result.stderr
    document = json.loads((out / "sysid.json").read_text())
    assert [i["kind"] for i in document["inputs"]] == ["thrust-stand CSV",
                                                       "flight log (rosbag2 MCAP)"]
    assert document["parameters"]["observation_latency"]["value"] == pytest.approx(0.01,
                                                                                   abs=0.001)
    assert "T_m_rotor4" in document["parameters"]
    assert not list(out.glob("*.png"))
    vehicle = load_vehicle(out / "vehicle.yaml")
    expected = (document["parameters"]["observation_latency"]["value"]
                + document["parameters"]["latency"]["value"])
    assert vehicle.delays.observation_delay == pytest.approx(expected, rel=1e-4)


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    def write(name: str, content: bytes) -> Path:
        path = tmp_path / name
        path.write_bytes(content)
        return path

    good = (tmp_path / "good.mcap")
    from atmo_deploy.flightlog import TOPICS, FlightLogWriter

    with FlightLogWriter(good) as log:
        log.write(TOPICS.events, "atmo_msgs/msg/FlightEvent", {"kind": "boot"}, 1)
    return {
        "empty": (write("empty.csv", b""), "empty file"),
        "delimiter": (write("pipe.csv", "Time (s)|ESC signal (µs)|Thrust (N)\n0|1000|0\n"
                            .encode()), "missing column"),
        "columns": (write("cols.csv", b"Time (s),Voltage (V)\n0,12\n"),
                    "columns found: 'time (s)', 'voltage (v)'"),
        "non-numeric": (write("text.csv", "Time (s),ESC signal (µs),Thrust (N)\n0,1000,0\n"
                              "1,1500,x1\n".encode()), "non-numeric value 'x1'"),
        "constant": (write("const.csv", ("Time (s),ESC signal (µs),Thrust (N)\n" + "".join(
            f"{k / 100},1500,5\n" for k in range(30))).encode()), "in all 30 rows"),
        "too few rows": (write("two.csv", "Time (s),ESC signal (µs),Thrust (N)\n0,1000,0\n"
                               "1,1500,5\n".encode()), "nothing could be identified"),
        "truncated": (write("cut.mcap", good.read_bytes()[:40]), "truncated"),
        "corrupt": (write("garbage.mcap", b"\x89MCAP0\r\n" + bytes(range(256)) * 4),
                    "corrupt"),
        "no topics": (good, "none of the topics sysid needs"),
    }


@pytest.mark.parametrize("case", ["empty", "delimiter", "columns", "non-numeric", "constant",
                                  "too few rows", "truncated", "corrupt", "no topics"])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path: Path, case: str) -> None:
    path, message = _bad_inputs(tmp_path)[case]
    out = tmp_path / "out"
    inputs = [path] if case == "too few rows" else [SAMPLE, path]
    result = _run("fit", *inputs, "-o", out)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("atmo-sysid: error: "), result.stderr
    assert message in lines[0]
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_simulate_stand_rejects_bad_flags(tmp_path: Path) -> None:
    result = _run("simulate-stand", tmp_path / "x.csv", "--rate", "0")
    assert result.returncode == 2 and "--rate must be positive" in result.stderr
    assert not (tmp_path / "x.csv").exists()


def test_fixed_seed_makes_the_report_reproducible(tmp_path: Path) -> None:
    from atmo_deploy.sysid.pipeline import FitOptions, run_fit

    documents = []
    for name in ("first", "second"):
        options = FitOptions(tmp_path / name, load_vehicle(None), plots=False, progress=False)
        documents.append(run_fit([SAMPLE], options).document["parameters"])
    assert documents[0] == documents[1]
    other = FitOptions(tmp_path / "third", load_vehicle(None), plots=False, progress=False,
                       seed=7)
    assert run_fit([SAMPLE], other).document["parameters"]["c_T"]["ci95"] != \
        documents[0]["c_T"]["ci95"]
