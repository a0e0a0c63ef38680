"""The observation/action contract: layout pinned slot by slot, frames, units, history, mapping."""

import numpy as np
import pytest

from atmo_deploy import contract
from atmo_deploy.frames import euler_zyx_to_quat, quat_to_matrix


def test_layout_name_and_sizes_are_pinned():
    assert contract.LAYOUT == "atmo-obs-v1"
    assert contract.LAYOUT_VERSION == 1
    assert contract.OBS_SIZE == 69
    assert contract.ACTION_SIZE == 5
    assert contract.HISTORY_LENGTH == 10


def test_every_field_slice_frame_unit_and_noise():
    expected = [
        ("goal_minus_position", 0, 3, "m", 0.005, "world ENU"),
        ("rotation_matrix", 3, 12, "1", 0.005, "body FLU -> world ENU, row-major"),
        ("velocity", 12, 15, "m/s", 0.035, "world ENU"),
        ("rates", 15, 18, "rad/s", 0.035, "body FLU"),
        ("tilt", 18, 19, "rad", 0.018, "arm tilt"),
        ("action_history", 19, 69, "1", 0.0, "most recent first"),
    ]
    assert [f.name for f in contract.FIELDS] == [e[0] for e in expected]
    for field, (name, start, stop, unit, noise, frame) in zip(contract.FIELDS, expected,
                                                              strict=True):
        assert (field.name, field.start, field.stop, field.unit, field.noise) == (
            name, start, stop, unit, noise)
        assert frame in field.frame
    assert contract.FIELDS[-1].stop == contract.OBS_SIZE
    scale = contract.noise_scale()
    assert scale.shape == (69,)
    assert np.all(scale[0:3] == 0.005) and np.all(scale[12:18] == 0.035)
    assert scale[18] == 0.018 and np.all(scale[19:] == 0.0)


def test_build_observation_places_each_value_hand_made_state():
    # Yawed +90 deg: body x (forward) points to world y (north); R[1, 0] = 1 (row-major slot 6).
    rotation = quat_to_matrix(euler_zyx_to_quat(0.0, 0.0, np.pi / 2))[None]
    history = contract.ActionHistory(1)
    history.push(np.array([[0.1, 0.2, 0.3, 0.4, 0.5]]))
    history.push(np.array([[-0.1, -0.2, -0.3, -0.4, -0.5]]))
    obs = contract.build_observation(np.array([[1.0, -2.0, -1.5]]), rotation,
                                     np.array([[0.3, 0.2, -0.5]]), np.array([[0.01, 0.02, 0.03]]),
                                     np.array([0.7]), history.values)
    assert obs.shape == (1, 69) and obs.dtype == np.float32
    o = obs[0]
    np.testing.assert_allclose(o[0:3], [1.0, -2.0, -1.5])
    np.testing.assert_allclose(o[3:12], [0, -1, 0, 1, 0, 0, 0, 0, 1], atol=1e-7)
    assert o[6] == pytest.approx(1.0)  # R[1, 0]: world y component of body x
    np.testing.assert_allclose(o[12:15], [0.3, 0.2, -0.5], rtol=1e-6)
    np.testing.assert_allclose(o[15:18], [0.01, 0.02, 0.03], rtol=1e-6)
    assert o[18] == pytest.approx(0.7)
    np.testing.assert_allclose(o[19:24], [-0.1, -0.2, -0.3, -0.4, -0.5], rtol=1e-6)  # newest
    np.testing.assert_allclose(o[24:29], [0.1, 0.2, 0.3, 0.4, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(o[29:69], 0.0)


def test_action_history_shift_clip_and_reset_per_env():
    history = contract.ActionHistory(2)
    for k in range(12):
        history.push(np.full((2, 5), float(k)))
    # Most recent first, clipped to [-1, 1]; values >= 1 stored as 1.
    assert history.values.shape == (2, 10, 5)
    history.push(np.array([[0.5] * 5, [-3.0] * 5]))
    np.testing.assert_array_equal(history.last, [[0.5] * 5, [-1.0] * 5])
    history.reset(np.array([1]))
    np.testing.assert_array_equal(history.values[1], np.zeros((10, 5)))
    assert history.values[0, 0, 0] == 0.5 and history.values[0, 1, 0] == 1.0
    np.testing.assert_array_equal(contract.RESET_ACTION, np.zeros(5))
    assert history.flat().shape == (2, 50)


def test_map_action_hand_cases():
    motors, tilt = contract.map_action(np.array([[-1.0, 0.0, 1.0, 3.0, -0.25]]))
    np.testing.assert_allclose(motors, [[0.0, 0.5, 1.0, 1.0]])
    np.testing.assert_allclose(tilt, [-0.25])
    _, tilt_released = contract.map_action(np.array([0.0, 0.0, 0.0, 0.0, -0.25]),
                                           tilt_rate_min=0.0)
    assert tilt_released == 0.0
    motors, tilt = contract.map_action(np.array([-0.044, -0.044, -0.044, -0.044, 2.0]))
    np.testing.assert_allclose(motors, [0.478] * 4)
    assert tilt == 1.0
