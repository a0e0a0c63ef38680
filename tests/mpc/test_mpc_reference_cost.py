"""Blended cost, tilt rule and descent reference against atmo-robot.md section 7."""

from __future__ import annotations

import numpy as np
import pytest

from atmo_deploy.mpc.cost import SIM_FLIGHT, SIM_NEAR_GROUND, BlendedCost, blend, stage_weights
from atmo_deploy.mpc.reference import (
    DescentReference,
    ReferenceConfig,
    predicted_tilt,
    tilt_rate_command,
)

COST = BlendedCost()
REF = ReferenceConfig()
Z_STAR = 0.403  # m, atmo-robot.md section 3/7
Z_G = 0.127


def test_blend_follows_height_ramp_and_cos_tilt():
    assert blend(COST, 1.0, 0.0) == 1.0
    assert blend(COST, Z_STAR, 0.0) == pytest.approx(1.0)
    assert blend(COST, Z_G, 0.0) == pytest.approx(0.0)
    assert blend(COST, 0.05, 0.0) == 0.0
    assert blend(COST, (Z_STAR + Z_G) / 2, 0.0) == pytest.approx(0.5)
    assert blend(COST, 1.0, np.radians(60.0)) == pytest.approx(0.5)
    assert blend(COST, (Z_STAR + Z_G) / 2, np.pi / 2) == pytest.approx(0.0)


def test_stage_weights_blend_the_two_sets():
    q, r = stage_weights(COST, np.array([1.0, 0.0, 0.25]))
    np.testing.assert_allclose(q[0], SIM_FLIGHT.q)
    np.testing.assert_allclose(r[0], [0.1] * 4)
    np.testing.assert_allclose(q[1], SIM_NEAR_GROUND.q)
    np.testing.assert_allclose(r[1], [3.0] * 4)
    np.testing.assert_allclose(q[2], 0.25 * SIM_FLIGHT.q + 0.75 * SIM_NEAR_GROUND.q)
    np.testing.assert_allclose(r[2], [0.25 * 0.1 + 0.75 * 3.0] * 4)


def test_tilt_rule():
    fifty = np.radians(50.0)
    assert tilt_rate_command(REF, np.radians(20.0), 1.2, Z_STAR) == 1.0
    assert tilt_rate_command(REF, fifty + 1e-3, 1.2, Z_STAR) == 0.0
    assert tilt_rate_command(REF, fifty + 1e-3, 0.3, Z_STAR) == 1.0


def test_predicted_tilt_stops_at_the_flight_tilt_until_below_z_star():
    rate = np.pi / 8
    heights = np.array([1.0] * 8 + [0.3] * 4)
    tilts = predicted_tilt(REF, np.radians(40.0), heights, 0.1, rate, np.pi / 2, Z_STAR)
    assert tilts[0] == pytest.approx(np.radians(40.0))
    assert tilts[1] == pytest.approx(np.radians(40.0) + 0.1 * rate)
    assert tilts[7] == pytest.approx(np.radians(50.0))
    assert tilts[8] == pytest.approx(np.radians(50.0))
    assert tilts[9] == pytest.approx(np.radians(50.0) + 0.1 * rate)
    assert np.all(np.diff(tilts) >= 0.0)


def test_descent_reference_descends_at_half_a_metre_per_second_and_pauses():
    reference = DescentReference(REF)
    reference.start(time_s=1.0, height_m=1.25, yaw_rad=0.3)
    low_tilt = np.zeros(21)
    ref = reference.states(1.0, low_tilt, 0.1)
    heights = -ref[:, 2]
    assert heights[0] == pytest.approx(1.25)
    assert heights[1] == pytest.approx(1.20)
    assert heights.min() == pytest.approx(REF.pause_height_m)  # paused: tilt below 50 deg
    assert ref[0, 8] == pytest.approx(0.5)
    assert ref[-1, 8] == 0.0
    np.testing.assert_allclose(ref[:, 3], 0.3)
    np.testing.assert_allclose(ref[:, [0, 1, 4, 5, 6, 7, 9, 10, 11]], 0.0)
    # Arms at the flight tilt: the reference goes on to the ground.
    ready = np.full(21, np.radians(50.0))
    later = reference.states(2.0, ready, 0.1)
    assert -later[0, 2] == pytest.approx(0.75)
    assert -later[-1, 2] == pytest.approx(0.0)
