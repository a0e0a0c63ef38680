"""The --controller seam: the MPC baseline flies through the same runtime, CLI and loop."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from atmo_deploy.flightlog import TOPICS, read_flight_log

pytestmark = pytest.mark.realtime


def test_mpc_flies_through_the_same_loop(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim", "--speed", "1",
         "--controller", "mpc", "--stale-limit-ms", "300", "--log", str(tmp_path / "f.mcap"),
         "--report", str(tmp_path / "r.json")],
        capture_output=True, text=True, timeout=180, env=dict(os.environ, MAVLINK20="1"))
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["controller"] == "mpc", result.stdout + result.stderr
    assert report["failsafe"] is None and report["landed_by"] == "controller", result.stdout
    assert report["touchdown_speed"] <= 1.0 and report["distance_to_goal"] <= 0.4
    assert report["touchdown_tilt_deg"] >= 55.0  # issue 7's bar for the MPC (paper: 60 deg)
    log = read_flight_log(tmp_path / "f.mcap")
    sent = log.arrays(TOPICS.actuator_motors_in, "control")[:, :4]
    assert sent.std(axis=0).max() > 0.01  # the MPC's commands, not a constant stream
    assert not log.has(TOPICS.policy)  # no policy observation for a non-policy controller
