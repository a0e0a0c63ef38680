"""Best-policy selection: the quality score against the bar, and rescoring on resume."""

import pytest

from atmo_deploy.train.report import quality_score
from atmo_deploy.train.runner import _rescore


def summary(success, tilt, speed):
    return {"success_rate": success, "touchdown_tilt_deg_mean": tilt,
            "touchdown_speed_mean": speed}


def test_quality_score_is_the_worst_ratio_to_the_bar():
    assert quality_score(summary(0.95, 65.0, 0.6)) == pytest.approx(1.0)
    # 97.7 % at 64.3 deg misses the tilt bar: 64.3 / 65 = 0.989 ...
    assert quality_score(summary(0.977, 64.3, 0.49)) == pytest.approx(64.3 / 65.0)
    # ... and loses to 96.5 % at 66.4 deg and 0.575 m/s, which meets all three.
    assert quality_score(summary(0.965, 66.4, 0.575)) == pytest.approx(0.965 / 0.95)
    assert quality_score(summary(1.0, 80.0, 1.2)) == pytest.approx(0.5)
    assert quality_score(summary(0.0, None, None)) == 0.0


def test_rescore_keeps_the_best_row_of_a_resumed_run():
    curve = [dict(summary(0.5, 50.0, 0.5), score=0.9), dict(summary(0.96, 66.0, 0.5), score=0.3)]
    state = {"curve": curve, "best_score": 0.9}
    _rescore(state)
    assert state["best_row"] == 0  # the row whose weights are the stored best actor
    assert state["best_score"] == pytest.approx(0.5 / 0.95)  # success is its worst ratio
    assert curve[1]["score"] == pytest.approx(0.96 / 0.95)
