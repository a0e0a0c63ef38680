"""`atmo-train approach`: the touchdown approach by thrust band, held against the evaluation's
own touchdown figures, and its CLI (real subprocesses)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from atmo_deploy.train.approach import THRUST_BANDS, approach_profile, approach_table
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.evaluate import EvalSpec, evaluate
from atmo_deploy.vehicle import load_vehicle

SHIPPED = Path(__file__).resolve().parents[2] / "policies" / "atmo"
pytestmark = pytest.mark.skipif(not (SHIPPED / "policy.json").is_file(),
                                reason="no shipped policy")


def test_the_profile_ends_at_the_evaluations_touchdown():
    vehicle = load_vehicle(None)
    ranges = default_ranges(vehicle)
    spec = EvalSpec(episodes=48, seed=5)
    # 0.5 s: no episode (1-2 m start, at most 2 m/s) reaches the ground that soon, so every
    # touched-down episode is in a band and the band means add up to the evaluation's
    profile = approach_profile(str(SHIPPED), vehicle, spec, ranges, window_s=0.5)
    outcome = evaluate(str(SHIPPED), vehicle, spec, ranges=ranges).outcome
    touched = outcome.touched_down
    assert touched.sum() >= 40
    assert len(profile.bands) == len(THRUST_BANDS)
    assert profile.time_before_s.shape == (26,)
    assert profile.time_before_s[0] == pytest.approx(0.5) and profile.time_before_s[-1] == 0.0
    counts = np.array([band.episodes for band in profile.bands])
    assert counts.sum() == touched.sum() and (counts > 0).all()

    def pooled(field: str, index: int) -> float:
        values = np.array([getattr(band, field)[index] for band in profile.bands])
        return float(np.sum(values * counts) / counts.sum())

    # at the contact step the tilt is the touchdown tilt; the step before it, the speed is the
    # touchdown speed (the descent speed before the contact)
    touchdown_tilt = np.degrees(outcome.touchdown_tilt_rad[touched]).mean()
    assert pooled("tilt_deg", -1) == pytest.approx(touchdown_tilt, abs=1e-6)
    assert pooled("descent_speed", -2) == pytest.approx(
        outcome.touchdown_speed[touched].mean(), abs=1e-6)
    for band in profile.bands:
        assert band.height_m[0] > band.height_m[-1] > 0.0  # it comes down to the wheels
        assert np.all(np.diff(band.tilt_deg) > -0.5)  # the shipped policy tilts on, to contact
    lines = approach_table(profile)
    assert lines[0] == str(SHIPPED) and len(lines) == 2 + len(THRUST_BANDS) + 1


def atmo_train(*args):
    return subprocess.run([sys.executable, "-m", "atmo_deploy.train.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_prints_json_and_writes_the_figure(tmp_path):
    figure = tmp_path / "approach.png"
    result = atmo_train("approach", "--policy", str(SHIPPED), "--episodes", "24",
                        "--window", "1.0", "--figure", str(figure), "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    (profile,) = data["profiles"]
    assert len(profile["time_before_s"]) == 51
    assert [len(band["tilt_deg"]) for band in profile["bands"]] == [51] * len(THRUST_BANDS)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("args", "message"), [
    (("--window", "9"), "--window 9.0 s: expected more than 0 and at most 4 s"),
    (("--episodes", "0"), "--episodes must be at least 1"),
])
def test_cli_bad_arguments_are_one_line(args, message):
    result = atmo_train("approach", "--policy", str(SHIPPED), *args)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"atmo-train: error: {message}"]


def test_cli_missing_policy_is_one_line(tmp_path):
    result = atmo_train("approach", "--policy", str(tmp_path / "absent"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "absent" in lines[0] and "Traceback" not in result.stderr
