"""vehicle.yaml: defaults, round trip and clear errors on bad input."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from atmo_deploy.vehicle import (
    VehicleError,
    default_vehicle,
    load_vehicle,
    save_vehicle,
    vehicle_from_dict,
)


def _defaults() -> dict:
    return default_vehicle().to_dict()


def test_defaults_are_the_reference_atmo():
    vehicle = default_vehicle()
    assert vehicle.total_mass == pytest.approx(5.488)
    assert vehicle.rotors.thrust_coefficient == (28.15,) * 4
    assert vehicle.rotors.moment_coefficient == (0.018,) * 4
    assert vehicle.rotors.time_constant == 0.15
    assert vehicle.tilt.rate_limit == pytest.approx(3.141592653589793 / 8)
    assert vehicle.geometry.wheel_radius == 0.125
    assert vehicle.control_substeps == 4


def test_save_and_load_round_trip(tmp_path):
    vehicle = default_vehicle().replace(rotors={"thrust_coefficient": [27.0, 28.0, 29.0, 30.0]})
    path = tmp_path / "vehicle.yaml"
    save_vehicle(vehicle, path)
    assert load_vehicle(path) == vehicle
    assert not list(tmp_path.glob("*.tmp"))


def test_replace_validates():
    with pytest.raises(VehicleError, match="thrust_coefficient"):
        default_vehicle().replace(rotors={"thrust_coefficient": [-1.0] * 4})


def _mutated(path: tuple[str, ...], value):
    data = _defaults()
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("mass", "base_mass"), -2.33, "'mass.base_mass' must be positive"),
        (("mass", "arm_inertia"), [0.01, 0.01, 0.01, 0.5, 0, 0],
         "'mass.arm_inertia' must be positive definite"),
        (("mass", "rotor_inertia"), [1e-5, 1e-5], "'mass.rotor_inertia' must have 3 values"),
        (("rotors", "thrust_coefficient"), [28.15, 0.0, 28.15, 28.15],
         "'rotors.thrust_coefficient' must be positive"),
        (("rotors", "time_constant"), 0.0, "'rotors.time_constant' must be positive"),
        (("rotors", "pwm_max"), 900, "'rotors.pwm_max' must exceed"),
        (("rotors", "thr_mdl_fac"), 1.5, "'rotors.thr_mdl_fac' must lie in"),
        (("rotors", "efficiency"), "full", "'rotors.efficiency' must be a list"),
        (("tilt", "rate_limit"), "fast", "'tilt.rate_limit' must be a number"),
        (("simulation", "control_period"), 0.021, "whole multiple"),
        (("rotors", "time_constant"), KeyError, "missing key 'rotors.time_constant'"),
        (("rotors", "thrust_coefficent"), 28.0, "unknown key 'rotors.thrust_coefficent'"),
    ],
)
def test_bad_values_name_the_key_and_file(path, value, message):
    with pytest.raises(VehicleError, match=message.replace("(", r"\(")) as error:
        vehicle_from_dict(_mutated(path, value), "my.yaml")
    assert str(error.value).startswith("my.yaml: ")
    assert "\n" not in str(error.value)


def test_scalar_coefficients_broadcast_to_all_rotors():
    vehicle = vehicle_from_dict(_mutated(("rotors", "thrust_coefficient"), 30.0))
    assert vehicle.rotors.thrust_coefficient == (30.0,) * 4


def test_unknown_top_level_key_and_wrong_schema():
    data = _defaults()
    data["extra"] = 1
    with pytest.raises(VehicleError, match="unknown key 'extra'"):
        vehicle_from_dict(data, "v.yaml")
    data = _defaults()
    data["schema"] = "atmo-vehicle/99"
    with pytest.raises(VehicleError, match="this version reads"):
        vehicle_from_dict(data, "v.yaml")


def test_file_errors(tmp_path):
    with pytest.raises(VehicleError, match="no such vehicle file"):
        load_vehicle(tmp_path / "absent.yaml")
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(VehicleError, match="empty vehicle file"):
        load_vehicle(empty)
    broken = tmp_path / "broken.yaml"
    broken.write_text("mass: [1, 2\nrotors: {")
    with pytest.raises(VehicleError, match="not valid YAML at line"):
        load_vehicle(broken)


def _run_mjcf(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "atmo_deploy.hil.cli", "mjcf", *args],
        capture_output=True, text=True, timeout=60,
    )


def test_cli_writes_mjcf(tmp_path):
    out = tmp_path / "atmo.xml"
    result = _run_mjcf("-o", str(out))
    assert result.returncode == 0, result.stderr
    import mujoco

    assert mujoco.MjModel.from_xml_path(str(out)).nu == 5


def test_cli_bad_vehicle_gives_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "vehicle.yaml"
    data = _defaults()
    data["mass"]["base_mass"] = -1
    bad.write_text(yaml.safe_dump(data))
    result = _run_mjcf("--vehicle", str(bad), "-o", str(tmp_path / "atmo.xml"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "mass.base_mass" in lines[0] and str(bad) in lines[0]
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "atmo.xml").exists()
