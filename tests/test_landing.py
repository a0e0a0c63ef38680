"""The shared landing-outcome definition on hand-made sample sequences."""

from __future__ import annotations

import numpy as np
import pytest

from atmo_deploy.landing import TouchdownTracker


def _feed(tracker: TouchdownTracker, samples: list[dict]) -> None:
    for sample in samples:
        tracker.update(**sample)


def _sample(t, wheel, base, tilt, vz, dist, terminated=None):
    return {
        "time_s": t,
        "wheel_contact": np.array(wheel),
        "base_contact": np.array(base),
        "tilt_rad": np.array(tilt),
        "vertical_velocity": np.array(vz),
        "distance_xy": np.array(dist),
        "terminated": None if terminated is None else np.array(terminated),
    }


def test_three_episodes_worked_by_hand():
    # Episode 0: descends at 0.5 m/s, wheels touch at t = 0.04 with tilt 1.2 rad, 0.1 m away.
    # Episode 1: lands on its belly first (base contact at t = 0.02), wheels later.
    # Episode 2: terminated at t = 0.02 before any contact.
    tracker = TouchdownTracker(3)
    _feed(tracker, [
        _sample(0.00, [0, 0, 0], [0, 0, 0], [1.0, 0.3, 0.0], [-0.5, -1.5, -0.1], [0.1, 0.2, 1.0]),
        _sample(0.02, [0, 0, 0], [0, 1, 0], [1.1, 0.3, 0.0], [-0.5, -1.2, -0.1], [0.1, 0.2, 1.6],
                terminated=[0, 0, 1]),
        _sample(0.04, [1, 1, 1], [0, 1, 0], [1.2, 0.4, 0.0], [-0.1, 0.0, 0.0], [0.1, 0.2, 9.9]),
        _sample(0.06, [1, 1, 1], [0, 1, 0], [1.3, 0.5, 0.0], [0.0, 0.0, 0.0], [0.15, 0.2, 9.9]),
    ])
    outcome = tracker.outcome()
    np.testing.assert_array_equal(outcome.touched_down, [True, True, False])
    np.testing.assert_array_equal(outcome.belly_landing, [False, True, False])
    np.testing.assert_array_equal(outcome.terminated, [False, False, True])
    np.testing.assert_array_equal(outcome.success, [True, False, False])
    assert outcome.touchdown_time_s[0] == pytest.approx(0.04)
    assert outcome.touchdown_tilt_rad[0] == pytest.approx(1.2)
    # Impact speed is the descent rate of the last airborne sample, positive down.
    assert outcome.touchdown_speed[0] == pytest.approx(0.5)
    assert outcome.touchdown_speed[1] == pytest.approx(1.2)
    assert outcome.final_distance[0] == pytest.approx(0.15)
    # After termination, later samples are ignored.
    assert outcome.final_distance[2] == pytest.approx(1.6)
    assert np.isnan(outcome.touchdown_speed[2])


@pytest.mark.parametrize(("speed", "distance", "success"), [
    (0.99, 0.39, True), (1.01, 0.1, False), (0.5, 0.41, False),
])
def test_success_thresholds(speed, distance, success):
    tracker = TouchdownTracker(1)
    tracker.update(0.0, [False], [False], [1.2], [-speed], [distance])
    tracker.update(0.02, [True], [False], [1.2], [0.0], [distance])
    assert bool(tracker.outcome().success[0]) is success
