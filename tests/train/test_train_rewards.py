"""Each reward term on a hand-made two-environment state, against hand-computed values."""

import math

import numpy as np
import pytest

from atmo_deploy.train import rewards
from atmo_deploy.train.config import RewardConfig

DT = 0.02


def inputs(**overrides):
    values = dict(
        dt=DT,
        velocity_enu=np.array([[0.3, -0.4, -0.5], [0.0, 0.0, 0.0]]),
        rates_flu=np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]),
        action=np.array([[0.5, 0.5, 0.5, 0.5, 1.0], [0.0] * 5]),
        previous_action=np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 5]),
        motors=np.array([[0.75, 0.75, 0.75, 0.75], [0.5, 0.5, 0.5, 0.5]]),
        rotation_zz=np.array([0.8, 1.0]),
        height=np.array([1.0, 0.2]),
        distance_xy=np.array([0.25, 0.5]),
        tilt_rad=np.array([np.pi / 2, np.pi / 2 - 1.0]),
        wheel_contact=np.array([True, True]),
        first_contact=np.array([True, False]),
        touchdown_now=np.array([True, False]),
        touchdown_tilt_rad=np.array([math.radians(60.0), 0.0]),
        touchdown_speed=np.array([0.75, 0.0]),
        touchdown_distance=np.array([0.25, 0.0]),
        contact_force_change=np.array([50.0, 0.0]),
        died=np.array([False, True]),
        timed_out=np.array([True, False]),
    )
    values.update(overrides)
    return rewards.RewardInputs(**values)


# Gates as hand-worked below: tilt 45 -> 75 deg, speed 0.5 -> 1.0 m/s, half the bonus lost at
# the radius.
CFG = RewardConfig(touchdown_tilt_low=math.radians(45.0), touchdown_tilt_high=math.radians(75.0),
                   touchdown_speed_good=0.5, touchdown_speed_bad=1.0, touchdown_centering=0.5)


def test_penalty_terms_hand_computed():
    x = inputs()
    np.testing.assert_allclose(rewards.lin_vel(x, CFG), [DT * 0.50, 0.0])  # .09+.16+.25
    np.testing.assert_allclose(rewards.ang_vel(x, CFG), [DT * 5.0, 0.0])
    np.testing.assert_allclose(rewards.spin(x, CFG), [DT * 9.0, 0.0])
    np.testing.assert_allclose(rewards.action_rate(x, CFG), [DT * 2.0, 0.0])  # 4*.25 + 1
    np.testing.assert_allclose(rewards.ground_thrust(x, CFG), [DT * 2.25, 0.0])  # latched only
    np.testing.assert_allclose(rewards.orientation(x, CFG), [DT * 0.2, 0.0])
    np.testing.assert_allclose(rewards.died(x, CFG), [0.0, 1.0])
    np.testing.assert_allclose(rewards.impulse(x, CFG), [DT * 50.0 * DT, 0.0])
    # Env 0 timed out after touching down: no penalty; a timeout without contact: 1.
    np.testing.assert_allclose(rewards.no_touchdown(x, CFG), [0.0, 0.0])
    hovering = inputs(first_contact=np.array([False, False]))
    np.testing.assert_allclose(rewards.no_touchdown(hovering, CFG), [1.0, 0.0])


def test_task_terms_hand_computed():
    x = inputs()
    np.testing.assert_allclose(rewards.distance_xy(x, CFG), DT * np.exp([-1.0, -2.0]))
    np.testing.assert_allclose(rewards.distance_linear(x, CFG), [DT * 0.25, DT * 0.5])
    # env 0 has touched down (descending = 1); env 1 hovers at 0.2 m, where 0.75/s * 0.2 m is
    # below the floor, so the target is 0.25 m/s: exp(-(0 + .25)^2 / .25).
    np.testing.assert_allclose(rewards.descending(x, CFG), [DT, DT * math.exp(-0.25)])
    np.testing.assert_allclose(rewards.descent_target(np.array([2.0, 0.4, 0.05]), CFG),
                               [0.5, 0.3, 0.25])
    released = RewardConfig(descent_slowdown=1e6)
    np.testing.assert_allclose(rewards.descending(x, released), [DT, DT * math.exp(-1.0)])
    # Width 1 rad^2: exp(0) and exp(-1).
    np.testing.assert_allclose(rewards.tilt(x, CFG), [DT, DT * math.exp(-1.0)])
    released = RewardConfig(tilt_width=0.25, tilt_height_gate=True)
    np.testing.assert_allclose(rewards.tilt(x, released),
                               [DT * math.exp(-4.0), DT * math.exp(-4.0) * math.exp(-0.16)])


def test_touchdown_gates_and_gated_contact():
    # Tilt gate: 45 deg -> 0, 60 deg -> 0.5, 75 deg -> 1; speed gate 0.5 -> 1, 0.75 -> .5, 1 -> 0.
    np.testing.assert_allclose(
        rewards.touchdown_tilt_gate(np.radians([30.0, 45.0, 60.0, 75.0, 90.0]), CFG),
        [0.0, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(rewards.touchdown_speed_gate(np.array([0.2, 0.5, 0.75, 1.0, 2.0]),
                                                            CFG), [1.0, 1.0, 0.5, 0.0, 0.0])
    x = inputs()
    # env 0: inside 0.4 m, touchdown tilt 60 deg -> gate 0.5; env 1 outside the radius.
    np.testing.assert_allclose(rewards.contact_in_acceptance(x, CFG), [DT * 0.5, 0.0])
    ungated = RewardConfig(gate_contact_on_touchdown_tilt=False)
    np.testing.assert_allclose(rewards.contact_in_acceptance(x, ungated), [DT, 0.0])
    # Bonus: 0.5 (tilt) * 0.5 (speed 0.75 m/s) * (1 - 0.5 * 0.25 / 0.4) (centring), only at
    # the touchdown step.
    np.testing.assert_allclose(rewards.touchdown_bonus(x, CFG), [0.25 * 0.6875, 0.0])
    later = inputs(touchdown_now=np.array([False, False]))
    np.testing.assert_allclose(rewards.touchdown_bonus(later, CFG), [0.0, 0.0])


def test_compute_rewards_scales_and_names_every_term():
    x = inputs()
    total, terms = rewards.compute_rewards(x, CFG)
    assert set(terms) == set(rewards.TERMS)
    assert terms["died"][1] == pytest.approx(CFG.died)
    assert terms["touchdown_bonus"][0] == pytest.approx(CFG.touchdown_bonus * 0.25 * 0.6875)
    np.testing.assert_allclose(total, np.sum(list(terms.values()), axis=0))
    off = RewardConfig(touchdown_bonus=0.0)
    assert "touchdown_bonus" not in rewards.compute_rewards(x, off)[1]  # scale 0: not computed
