"""Reading runs back: `atmo-train compare` over run directories (curve.csv + policy.json)."""

import csv
import json

import pytest

from atmo_deploy.train import cli
from atmo_deploy.train.report import compare_runs, quality_score, summarize_run
from atmo_deploy.train.runner import CURVE_FIELDS


def fake_run(root, name, seed, rows, final):
    """A run directory as `atmo-train` leaves it: curve.csv and policy/policy.json."""
    run = root / name
    (run / "policy").mkdir(parents=True)
    with (run / "curve.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(CURVE_FIELDS))
        writer.writeheader()
        for wall_s, success, tilt, speed in rows:
            summary = {"success_rate": success, "touchdown_tilt_deg_mean": tilt,
                       "touchdown_speed_mean": speed}
            writer.writerow({"wall_s": wall_s, "env_steps": int(wall_s * 20_000),
                             "iteration": int(wall_s), "final_distance_mean": 0.2,
                             "score": quality_score(summary), **summary})
    success, tilt, speed = final
    meta = {"training": {"seed": seed, "wall_time_s": rows[-1][0], "env_steps": 123},
            "evaluation": {"episodes": 1000, "success_rate": success,
                           "touchdown_tilt_deg_mean": tilt, "touchdown_speed_mean": speed}}
    (run / "policy" / "policy.json").write_text(json.dumps(meta))
    return run


def test_minutes_to_bar_is_the_first_evaluation_meeting_all_three(tmp_path):
    rows = [(0.0, 0.0, None, None), (60.0, 0.97, 64.0, 0.5), (120.0, 0.96, 66.0, 0.61),
            (180.0, 0.95, 65.0, 0.6), (240.0, 0.99, 70.0, 0.4)]
    run = fake_run(tmp_path, "a", 3, rows, (0.97, 66.0, 0.55))
    summary = summarize_run(run)
    assert summary.minutes_to_bar == pytest.approx(3.0)  # 64 deg and 0.61 m/s miss the bar
    assert summary.env_steps_to_bar == pytest.approx(3.6)  # M env-steps at that evaluation
    assert summary.raw_env_steps_per_s is None  # a run from before the baseline was recorded
    assert (summary.seed, summary.episodes, summary.success_rate) == (3, 1000, 0.97)
    never = fake_run(tmp_path, "b", 4, rows[:3], (0.9, 60.0, 0.7))
    assert summarize_run(never).minutes_to_bar is None


def test_compare_gives_the_spread_and_one_figure(tmp_path):
    met = [(0.0, 0.0, None, None), (600.0, 0.96, 66.0, 0.5)]
    runs = [fake_run(tmp_path, f"seed{s}", s, met[:2] if s < 2 else met[:1], final)
            for s, final in enumerate([(0.96, 66.0, 0.50), (0.98, 68.0, 0.58),
                                       (0.90, 61.0, 0.70)])]
    result = compare_runs(runs, tmp_path / "curves.png")
    spread = result["spread"]
    assert spread["success_rate"] == {"median": 0.96, "min": 0.90, "max": 0.98}
    assert spread["touchdown_tilt_deg_mean"]["median"] == 66.0
    assert spread["minutes_to_bar"] == {"median": 10.0, "min": 10.0, "max": 10.0}
    assert spread["env_steps_to_bar"] == {"median": 12.0, "min": 12.0, "max": 12.0}
    assert spread["met"] == {"runs": 3, "met_bar": 2}
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_that_never_met_the_bar_count_as_the_latest_in_the_median(tmp_path):
    early, late = (0.0, 0.0, None, None), (600.0, 0.96, 66.0, 0.5)
    later = (1200.0, 0.96, 66.0, 0.5)
    curves = [[early, late], [early, (300.0, 0.5, 60.0, 0.5), later], [early], [early], [early]]
    runs = [fake_run(tmp_path, f"seed{s}", s, rows, (0.96, 66.0, 0.5))
            for s, rows in enumerate(curves)]
    # 10, 20 min and three never: the median falls on a run that never met the bar.
    assert compare_runs(runs)["spread"]["minutes_to_bar"] == {"median": None, "min": 10.0,
                                                              "max": 20.0}
    # 10, 20, never: the median is the second run, not the mean of the two that met it.
    assert compare_runs(runs[:3])["spread"]["env_steps_to_bar"] == {"median": 24.0,
                                                                    "min": 12.0, "max": 24.0}


def test_compare_cli_prints_a_table_and_fails_clearly_on_a_bad_run(tmp_path, capsys):
    run = fake_run(tmp_path, "good", 0, [(0.0, 0.0, None, None), (60.0, 0.96, 66.0, 0.5)],
                   (0.96, 66.0, 0.5))
    assert cli.main(["compare", str(run)]) == 0
    out = capsys.readouterr().out
    assert "good" in out and "1 of 1 runs met the quality bar" in out
    assert cli.main(["compare", str(tmp_path / "missing")]) == 2
    assert "not a finished atmo-train run" in capsys.readouterr().err
    (run / "policy" / "policy.json").write_text("{\"training\": {}}")
    assert cli.main(["compare", str(run)]) == 2
    err = capsys.readouterr().err
    assert "not a training bundle's metadata" in err and len(err.strip().splitlines()) == 1


def test_record_in_stores_the_comparison_in_the_bundle(tmp_path, capsys):
    runs = [fake_run(tmp_path, f"seed{s}", s, [(0.0, 0.0, None, None), (60.0, 0.96, 66.0, 0.5)],
                     (0.96, 66.0 + s, 0.5)) for s in range(3)]
    bundle = runs[1] / "policy"
    assert cli.main(["compare", *map(str, runs), "--record-in", str(bundle), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    meta = json.loads((bundle / "policy.json").read_text())
    assert meta["training"]["seed_spread"] == printed
    assert meta["training"]["seed"] == 1  # the rest of the metadata is kept
    assert printed["spread"]["touchdown_tilt_deg_mean"]["max"] == 68.0
    assert not list(bundle.glob("*.partial"))
