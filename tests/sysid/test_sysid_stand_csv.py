"""Stand CSV reader and static fits: the real recordings in ../shared and hand-made variants."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from atmo_deploy.errors import AtmoError
from atmo_deploy.sysid.stand_csv import G0, LBF_N, read_stand_csv
from atmo_deploy.sysid.stand_fit import StandSettings, fit_stand

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "thrust_stand"
SETTINGS = StandSettings(1000.0, 2000.0, 0.15, 0)


def _real(name: str) -> Path:
    path = SHARED / name
    if not path.is_file():
        pytest.skip(f"shared thrust-stand data not present ({SHARED})")
    return path


def _estimates(path: Path) -> dict:
    fit = fit_stand(read_stand_csv(path), SETTINGS)
    return {e.name: e for e in fit.estimates} | {"_warnings": fit.warnings}


@pytest.mark.parametrize("name", [
    "rcbenchmark_StepsTest20230624_2023-06-24_190243.csv",
    "rcbenchmark_StepsTest_2020-05-22_102946.csv",
    "rcbenchmark_StepsTest_2020-06-16_212137.csv",
    "rcbenchmark_StepsTest_2020-06-16_220513.csv",
    "tyto_TMotorF40.csv",
])
def test_every_real_file_fits_the_thrust_curve(name: str) -> None:
    result = _estimates(_real(name))
    assert result["c_T"].value > 0 and result["c_T"].quality["r2"] >= 0.98
    assert 0.0 <= result["thr_mdl_fac"].value <= 1.0
    low, high = result["c_T"].ci95
    assert low <= result["c_T"].value <= high
    # steps 3.5-7 s apart or a 20 Hz ramp: far too slow for T_m, said so
    assert result["T_m"].value is None and "too low" in result["T_m"].reason
    assert result["latency"].value is None


def test_k_omega2_matches_the_reference_table() -> None:
    """sysid.md §2.1: k_f 6.80e-8 (StepsTest 2020-06-16 220513) and 1.385e-6 (T-Motor F40)."""
    rc = _estimates(_real("rcbenchmark_StepsTest_2020-06-16_220513.csv"))["k_omega2"]
    tyto = _estimates(_real("tyto_TMotorF40.csv"))["k_omega2"]
    assert rc.value == pytest.approx(6.80e-8, rel=0.02) and rc.quality["r2"] >= 0.99
    assert tyto.value == pytest.approx(1.385e-6, rel=0.02) and tyto.quality["r2"] >= 0.99


def test_torque_sign_saturation_and_zero_rpm_quirks() -> None:
    result = _estimates(_real("rcbenchmark_StepsTest_2020-06-16_212137.csv"))
    warnings = " ".join(result["_warnings"])
    assert "saturates above 1840 us" in warnings  # SOURCES.md: saturates above ~1840 µs
    assert "negative sign convention" in warnings
    assert "deadband" in warnings and "electrical RPM" in warnings
    assert result["c_M"].value > 0


def test_torque_at_noise_level_gives_null_with_reason() -> None:
    result = _estimates(_real("rcbenchmark_StepsTest20230624_2023-06-24_190243.csv"))
    assert result["c_M"].value is None and "noise level" in result["c_M"].reason
    assert result["k_omega2"].value is None and "RPM" in result["k_omega2"].reason


@pytest.mark.parametrize("name", ["rcbenchmark_StepsTest_2020-05-22_102946.csv",
                                  "rcbenchmark_StepsTest_2020-06-16_220513.csv",
                                  "tyto_TMotorF40.csv"])
def test_positive_c_m_where_torque_is_above_noise(name: str) -> None:
    c_m = _estimates(_real(name))["c_M"]
    assert c_m.value > 0 and c_m.quality["r2"] > 0.95


def test_tyto_export_units_and_dot_operator_header() -> None:
    data = read_stand_csv(_real("tyto_TMotorF40.csv"))
    # first data row: 0.00019684485751411543 kgf, torque 0.000010310084959879 N⋅m
    assert data.thrust_n[0] == pytest.approx(0.00019684485751411543 * G0)
    assert data.torque_nm[0] == pytest.approx(0.000010310084959879)
    assert data.rpm_source == "optical" and data.rpm[1] == pytest.approx(25334.0)


def _write(tmp_path: Path, text: str, name: str = "stand.csv", encoding: str = "utf-8") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode(encoding))
    return path


def test_ascii_spellings_semicolons_lbf_and_quotes(tmp_path: Path) -> None:
    text = ('"Time (s)";"ESC signal (us)";"Thrust (lbf)";"Torque (N-m)";"Motor Speed (RPM)"\n'
            '0;1000;0;0;0\n1;1500;"1.5";0.02;6000\n2;2000;3;0.05;9000\n')
    data = read_stand_csv(_write(tmp_path, text))
    np.testing.assert_allclose(data.thrust_n, [0.0, 1.5 * LBF_N, 3 * LBF_N])
    np.testing.assert_allclose(data.command_us, [1000, 1500, 2000])
    np.testing.assert_allclose(data.torque_nm, [0.0, 0.02, 0.05])
    assert data.rpm_source == "optical"


def test_greek_mu_and_thrust_sign_flip(tmp_path: Path) -> None:
    text = ("Time (s),ESC signal (\u03bcs),Thrust (N),\n0,1100,-0.5,\n1,1500,-5.0,\n"
            "2,1900,-12.0,\n")
    data = read_stand_csv(_write(tmp_path, text))
    np.testing.assert_allclose(data.thrust_n, [0.5, 5.0, 12.0])
    assert any("sign flipped" in w for w in data.warnings)


@pytest.mark.parametrize("text, message", [
    ("", "empty file"),
    ("Time (s)|ESC signal (µs)|Thrust (N)\n0|1000|0\n", "missing column"),
    ("Time (s),Voltage (V),Current (A)\n0,12,1\n", "columns found: 'time (s)', 'voltage (v)'"),
    ("Time (s),ESC signal (µs),Thrust (N)\n0,1000,0\n1,1500,abc\n", "'abc' in column 'Thrust "
     "(N)' at line 3"),
    ("Time (s),ESC signal (µs),Thrust (N)\n", "no data rows"),
])
def test_bad_input_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(AtmoError) as info:
        read_stand_csv(_write(tmp_path, text))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_constant_command_is_an_error(tmp_path: Path) -> None:
    text = "Time (s),ESC signal (µs),Thrust (N)\n" + "".join(
        f"{0.01 * k},1500,{5 + 0.01 * (k % 3)}\n" for k in range(50))
    with pytest.raises(AtmoError, match="1500 µs in all 50 rows"):
        fit_stand(read_stand_csv(_write(tmp_path, text)), SETTINGS)
