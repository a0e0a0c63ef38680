"""Fast rotation arithmetic within one frame, on MuJoCo's C routines.

The per-sample estimator and controller code calls these thousands of times per simulated
second; numpy's broadcasting versions in :mod:`atmo_deploy.frames` cost ~20 µs each, these ~1 µs.
Nothing here changes frames (NED/ENU, FRD/FLU): that stays in :mod:`atmo_deploy.frames`.
Quaternions are (w, x, y, z), Hamilton, body -> world.
"""

from __future__ import annotations

import mujoco
import numpy as np


def rotation_matrix(quat: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix (body -> world) of a unit quaternion."""
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3)


def multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product q1 * q2."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, q1, q2)
    return out


def conjugate(quat: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    return np.array([quat[0], -quat[1], -quat[2], -quat[3]])


def rotate_body(quat: np.ndarray, rotation_vector_body: np.ndarray) -> np.ndarray:
    """``quat`` followed by a rotation vector (rad) in body axes, normalised."""
    out = np.array(quat, dtype=float)
    mujoco.mju_quatIntegrate(out, np.asarray(rotation_vector_body, dtype=float), 1.0)
    return out


def from_matrix(matrix: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 of a 3x3 rotation matrix."""
    out = np.empty(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(matrix, dtype=float).ravel())
    return out if out[0] >= 0.0 else -out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (numpy's general version costs ~15 µs)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def rotate_vector(quat: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """``vector`` (body axes) expressed in world axes."""
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, vector, quat)
    return out


def integrate_in_place(quat: np.ndarray, rate_body: np.ndarray, dt: float) -> None:
    """Advance ``quat`` (modified in place, kept unit) by body rate (rad/s) over dt (s)."""
    mujoco.mju_quatIntegrate(quat, rate_body, dt)
