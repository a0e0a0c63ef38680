"""The frames module: round trips and hand-checked cases."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from atmo_deploy import frames

finite = st.floats(min_value=-100, max_value=100, allow_nan=False)
vectors = st.tuples(finite, finite, finite).map(np.array)
angles = st.floats(min_value=-3.1, max_value=3.1)


@st.composite
def unit_quaternions(draw):
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def test_hand_checked_vectors():
    # North 1, East 2, Down 3 -> East 2, North 1, Up -3.
    np.testing.assert_allclose(frames.ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    # Forward 1, Right 2, Down 3 -> Forward 1, Left -2, Up -3.
    np.testing.assert_allclose(frames.frd_to_flu([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


def test_identity_attitudes_map_to_each_other():
    # A vehicle facing north, level: NED/FRD identity. In ENU/FLU its nose points north
    # (+y), so the FLU->ENU attitude is a yaw of +90 deg.
    q = frames.quat_ned_frd_to_enu_flu([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(frames.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(frames.quat_to_matrix(q) @ [0, 0, 1], [0, 0, 1], atol=1e-12)


@settings(max_examples=200)
@given(vectors)
def test_vector_round_trips(v):
    np.testing.assert_allclose(frames.enu_to_ned(frames.ned_to_enu(v)), v)
    np.testing.assert_allclose(frames.flu_to_frd(frames.frd_to_flu(v)), v)


@settings(max_examples=200)
@given(unit_quaternions())
def test_quaternion_round_trip(q):
    back = frames.quat_enu_flu_to_ned_frd(frames.quat_ned_frd_to_enu_flu(q))
    _assert_same_rotation(back, q)


def _assert_same_rotation(q1, q2):
    """q and -q are the same rotation (the sign is ambiguous when w = 0)."""
    sign = 1.0 if np.dot(q1, q2) >= 0 else -1.0
    np.testing.assert_allclose(sign * np.asarray(q1), q2, atol=1e-9)


@settings(max_examples=200)
@given(unit_quaternions(), vectors)
def test_quaternion_conversion_agrees_with_vector_conversions(q_ned_frd, body_frd):
    # Rotating a body vector then converting the world vector must equal converting both.
    world_ned = frames.quat_to_matrix(q_ned_frd) @ body_frd
    q_enu_flu = frames.quat_ned_frd_to_enu_flu(q_ned_frd)
    world_enu = frames.quat_to_matrix(q_enu_flu) @ frames.frd_to_flu(body_frd)
    np.testing.assert_allclose(world_enu, frames.ned_to_enu(world_ned), atol=1e-9)


@settings(max_examples=200)
@given(unit_quaternions())
def test_matrix_quaternion_round_trip(q):
    _assert_same_rotation(frames.matrix_to_quat(frames.quat_to_matrix(q)), q)


@settings(max_examples=200)
@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), angles)
def test_euler_round_trip(roll, pitch, yaw):
    q = frames.euler_zyx_to_quat(roll, pitch, yaw)
    np.testing.assert_allclose(frames.quat_to_euler_zyx(q), [roll, pitch, yaw], atol=1e-9)


def test_inertia_conversion_matches_reference_table():
    # atmo-robot.md: base inertia FRD (.., ixy -3.1e-5, ixz 4.6e-4, iyz 4e-5) -> FLU
    # (ixy 3.1e-5, ixz -4.6e-4, iyz 4e-5).
    flu = frames.inertia_frd_to_flu([0.0067, 0.011, 0.0088, -0.000031, 0.00046, 0.00004])
    np.testing.assert_allclose(flu, [0.0067, 0.011, 0.0088, 0.000031, -0.00046, 0.00004])
    matrix = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    np.testing.assert_allclose(frames.inertia_frd_to_flu(frames.inertia_frd_to_flu(matrix)),
                               matrix)
