"""The batched evaluator: explicit start states, body-frame pushes, efficiencies and fixed
parameters reach the simulation; outcomes come from the shared landing definition."""

import numpy as np
import pytest

from atmo_deploy.train.evaluate import EvalSpec, evaluate, summarize
from atmo_deploy.vehicle import load_model, load_vehicle, static_hover_trim

VEHICLE = load_vehicle(None)
TRIM = static_hover_trim(load_model(VEHICLE), 0.0)


def hover(obs):
    """A scripted policy: the nominal hover trim, no tilt motion."""
    action = np.zeros((obs.shape[0], 5), dtype=np.float32)
    action[:, :4] = 2.0 * TRIM - 1.0
    return action


def level_spec(n, **fields):
    return EvalSpec(episodes=n, randomize=False, noise=False, seed=0, delay_steps=1,
                    motor_time_constant=0.15, position_enu=np.tile([0.0, 0.0, 2.0], (n, 1)),
                    quat_enu_flu=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), tilt_rad=np.zeros(n),
                    push_start_s=np.full(n, 0.5), push_duration_s=np.full(n, 0.1), **fields)


def test_hover_policy_with_and_without_a_body_frame_push():
    c_t = float(np.mean(VEHICLE.rotors.thrust_coefficient))
    force = np.array([[0.0, 0.0, 0.0], [0.6 * c_t, 0.0, 0.0], [0.0, 0.6 * c_t, 0.0]])
    result = evaluate(hover, VEHICLE, level_spec(3, push_force_flu=force))
    out = result.outcome
    assert not out.touched_down.any() and not out.success.any()
    # Unpushed: hovers in place. Pushed 16.9 N for 0.1 s: 0.31 m/s sideways, then it drifts
    # (and, with no attitude control, tips over and leaves the envelope).
    assert out.final_distance[0] < 0.05
    assert out.final_distance[1] > 0.3 and out.final_distance[2] > 0.3
    assert result.summary["episodes"] == 3 and result.summary["success_rate"] == 0.0
    assert result.summary["touchdown_tilt_deg_mean"] is None


def test_rotor_efficiencies_upset_the_nominal_trim():
    nominal = evaluate(hover, VEHICLE, level_spec(1, push_force_flu=np.zeros((1, 3))))
    weak = evaluate(hover, VEHICLE, level_spec(1, push_force_flu=np.zeros((1, 3)),
                                               efficiency=(0.8, 0.9, 0.85, 1.1)))
    assert nominal.outcome.final_distance[0] < 0.05
    assert weak.outcome.terminated[0] or weak.outcome.final_distance[0] > 0.3


def test_summary_means_over_touchdowns_only():
    from atmo_deploy.landing import TouchdownTracker

    tracker = TouchdownTracker(2)
    tracker.update(0.02, np.array([False, False]), np.array([False, False]), np.array([1.0, 1.0]),
                   np.array([-0.5, -0.3]), np.array([0.1, 0.2]))
    tracker.update(0.04, np.array([True, False]), np.array([False, False]), np.array([1.2, 1.0]),
                   np.array([0.0, -0.3]), np.array([0.1, 0.2]))
    summary = summarize(tracker.outcome())
    assert summary["success_rate"] == 0.5 and summary["touchdown_rate"] == 0.5
    assert summary["touchdown_tilt_deg_mean"] == pytest.approx(np.degrees(1.2))
    assert summary["touchdown_speed_mean"] == pytest.approx(0.5)
    assert summary["final_distance_mean"] == pytest.approx(0.15)
