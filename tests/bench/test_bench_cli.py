"""atmo-bench end to end: real subprocess, real MuJoCo, real policy bundle and MPC."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest
import torch

from atmo_deploy.bench.grid import parse_grid
from atmo_deploy.bench.results import COLUMNS
from atmo_deploy.bench.runners import BenchConditions, run_policy_grid
from atmo_deploy.vehicle import default_vehicle

SHIPPED = Path(__file__).resolve().parents[2] / "policies" / "atmo"


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory) -> Path:
    """The shipped policy when it exists, else an untrained bundle (the mechanics are tested)."""
    if (SHIPPED / "policy.json").exists():
        return SHIPPED
    from atmo_deploy.contract import ACTION_SIZE, OBS_SIZE
    from atmo_deploy.train.export import bundle_metadata, export_bundle

    class Untrained(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = torch.nn.Sequential(torch.nn.Linear(OBS_SIZE, 32), torch.nn.ELU(),
                                           torch.nn.Linear(32, ACTION_SIZE), torch.nn.Tanh())

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.net(obs)

    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("bundle")
    export_bundle(Untrained(), out, bundle_metadata(0.02, -1.0, note="untrained test bundle"))
    return out


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "atmo_deploy.bench.cli", *args],
                          capture_output=True, text=True, timeout=600)


def test_policy_grid_is_reproducible_for_a_fixed_seed(policy_dir):
    vehicle = default_vehicle()
    grid = parse_grid("2x3")
    conditions = BenchConditions(observation_noise=True)
    first = run_policy_grid(policy_dir, vehicle, grid.pushes(), "nominal", 3, conditions)
    second = run_policy_grid(policy_dir, vehicle, grid.pushes(), "nominal", 3, conditions)
    assert len(first) == 6
    # NaN (no touchdown) compares equal to NaN here.
    np.testing.assert_equal([astuple(r) for r in first], [astuple(r) for r in second])
    other = run_policy_grid(policy_dir, vehicle, grid.pushes(), "nominal", 4, conditions)
    assert [r.seed for r in other] == [4] * 6


def test_disturbance_rl_and_mpc_both_conditions(policy_dir, tmp_path):
    out = tmp_path / "bench"
    result = _bench("disturbance", "--controller", "rl", "--policy", str(policy_dir),
                    "--controller", "mpc", "--all-conditions", "--grid", "2x2",
                    "--workers", "2", "--quiet", "-o", str(out))
    assert result.returncode == 0, result.stderr
    with (out / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) == 2 * 2 * 4  # controllers x conditions x pushes
    assert {r["controller"] for r in rows} == {"rl", "mpc"}
    assert {r["condition"] for r in rows} == {"nominal", "failure"}
    assert sorted({float(r["magnitude_cT"]) for r in rows}) == [0.6, 8.0]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["results"]) == {"rl/nominal", "rl/failure", "mpc/nominal", "mpc/failure"}
    for entry in summary["results"].values():
        assert 0.0 <= entry["success_rate"] <= 1.0
        assert entry["episodes"] == 4
    for condition in ("nominal", "failure"):
        png = out / f"heatmap_{condition}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    compare = _bench("compare", str(out), str(out), "-o", str(tmp_path / "cmp.png"))
    assert compare.returncode == 0, compare.stderr
    assert "rl/nominal" in compare.stdout
    assert (tmp_path / "cmp.png").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["disturbance", "--controller", "rl", "-o", "x"], "needs --policy"),
    (["disturbance", "--controller", "rl", "--policy", "/nonexistent", "-o", "x"],
     "no such file"),
    (["disturbance", "--controller", "mpc", "--grid", "8", "-o", "x"], "expected ROWSxCOLS"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "atmo_deploy.bench.cli", *args],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_compare_needs_results(tmp_path):
    result = _bench("compare", str(tmp_path))
    assert result.returncode == 2
    assert "no summary.json or results.csv" in result.stderr


@pytest.mark.realtime  # the only flight here: the others simulate and keep no wall clock
@pytest.mark.skipif(not (SHIPPED / "policy.json").exists(), reason="no shipped policy")
def test_hil_backend_flies_a_push_through_the_emulator_and_reports_the_gap(tmp_path,
                                                                            ray_address):
    out = tmp_path / "hil"
    # --hil-stale-limit-ms 300: as the other end-to-end flights, because this VM sometimes
    # leaves a process unscheduled for about 100 ms (docs/runtime.md).
    # --ray: both flights (calibration, then the push), each an emulator + runtime pair, run as
    # Ray tasks on the session's local instance (a HIL campaign in small); at twice real time.
    # The shipped policy flies (0.3 ms a tick): the MPC's 5-10 ms solves leave no margin in the
    # 10 ms of wall time a tick has at 2x when another test shares the two cores (it hit the
    # speed envelope there); the MPC flies the emulator at real time in its own tests.
    result = _bench("disturbance", "--controller", "rl", "--policy", str(SHIPPED),
                    "--backend", "hil", "--grid", "2x2",
                    "--subset", "1", "--hil-stale-limit-ms", "300", "--hil-speed", "2",
                    "--ray", ray_address,
                    "--quiet", "-o", str(out))
    assert result.returncode == 0, result.stderr
    with (out / "results.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 1
    assert float(rows[0]["magnitude_cT"]) == pytest.approx(0.6)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["backend"] == "hil"
    assert summary["config"]["stale_limit_ms"] == 300.0
    assert summary["config"]["ray"] == ray_address
    flights = summary["config"]["flights"]
    assert set(flights) == {"rl-calib", "rl-nominal-0"}
    assert all(f["ticks"] > 100 and f["state_age_ms_p50"] < 40.0 for f in flights.values()), \
        flights
    gap = summary["gap_hil_minus_mujoco"]
    assert len(gap["pushes"]) == 1
    # The smallest push: both paths land, and the emulated flight (EKF, MAVLink latency)
    # lands within 0.5 m/s and 0.3 m of the MuJoCo benchmark.
    assert gap["success_agreement"] == 1.0, (gap, flights)
    assert abs(gap["touchdown_speed_mean_abs"]) < 0.5, gap
    assert abs(gap["final_distance_mean_abs"]) < 0.3, gap
