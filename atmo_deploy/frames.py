"""The one place that converts between PX4/MAVLink frames and the MuJoCo model's frames.

Conventions:
- PX4 and MAVLink: world **NED** (x north, y east, z down), body **FRD** (x forward, y right,
  z down). Quaternions are Hamilton, ``(w, x, y, z)``, rotating body vectors into the world.
- The MuJoCo model and the training environment: world **ENU** (x east, y north, z up,
  REP-103), body **FLU** (x forward, y left, z up). Same quaternion convention.

World NED -> ENU swaps x and y and negates z; body FRD -> FLU negates y and z. Both maps are
their own inverse, so each pair of functions below shares one implementation but keeps two
names so that call sites say which way they convert.

The released ATMO code used "NWU" (a 180 deg rotation about x) for the world; it differs from
ENU by a 90 deg yaw, to which the yaw-randomised policy is indifferent. We use true ENU.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Matrix that maps NED world vectors to ENU (and back: it is an involution).
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Matrix that maps FRD body vectors to FLU (and back).
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])

# Unit quaternions (w, x, y, z) of the two frame changes above.
# NED->ENU is a rotation by pi about the axis (1, 1, 0)/sqrt(2).
_Q_ENU_FROM_NED = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
# FRD->FLU is a rotation by pi about x.
_Q_FRD_FROM_FLU = np.array([0.0, 1.0, 0.0, 0.0])


def _apply(matrix: FloatArray, vectors: ArrayLike) -> FloatArray:
    array = np.asarray(vectors, dtype=np.float64)
    if array.shape[-1] != 3:
        raise ValueError(f"expected vectors with 3 components, got shape {array.shape}")
    return array @ matrix.T


def ned_to_enu(vectors: ArrayLike) -> FloatArray:
    """World vectors (positions m, velocities m/s, forces N) from NED to ENU; shape (..., 3)."""
    return _apply(NED_TO_ENU, vectors)


def enu_to_ned(vectors: ArrayLike) -> FloatArray:
    """World vectors from ENU to NED; shape (..., 3)."""
    return _apply(NED_TO_ENU, vectors)


def frd_to_flu(vectors: ArrayLike) -> FloatArray:
    """Body vectors (rates rad/s, forces N, offsets m) from FRD to FLU; shape (..., 3)."""
    return _apply(FRD_TO_FLU, vectors)


def flu_to_frd(vectors: ArrayLike) -> FloatArray:
    """Body vectors from FLU to FRD; shape (..., 3)."""
    return _apply(FRD_TO_FLU, vectors)


def inertia_frd_to_flu(inertia: ArrayLike) -> FloatArray:
    """Inertia tensor (kg m^2) expressed in FRD axes -> the same tensor in FLU axes.

    Accepts a 3x3 matrix or the six values ``(ixx, iyy, izz, ixy, ixz, iyz)``; returns the same
    form. The diagonal is unchanged; ixy and ixz change sign, iyz does not.
    """
    array = np.asarray(inertia, dtype=np.float64)
    if array.shape == (6,):
        ixx, iyy, izz, ixy, ixz, iyz = array
        return np.array([ixx, iyy, izz, -ixy, -ixz, iyz])
    if array.shape == (3, 3):
        return FRD_TO_FLU @ array @ FRD_TO_FLU
    raise ValueError(f"expected a 3x3 inertia or 6 values, got shape {array.shape}")


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product q1 * q2 of (w, x, y, z) quaternions; broadcasts over leading axes."""
    a = np.asarray(q1, dtype=np.float64)
    b = np.asarray(q2, dtype=np.float64)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def _canonical(q: FloatArray) -> FloatArray:
    """Unit quaternion with non-negative w (q and -q are the same rotation)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    return q * sign


def quat_ned_frd_to_enu_flu(q_ned_frd: ArrayLike) -> FloatArray:
    """Attitude FRD-body -> NED-world quaternion (w, x, y, z) to FLU-body -> ENU-world."""
    q = quat_multiply(quat_multiply(_Q_ENU_FROM_NED, q_ned_frd), _Q_FRD_FROM_FLU)
    return _canonical(q)


def quat_enu_flu_to_ned_frd(q_enu_flu: ArrayLike) -> FloatArray:
    """Attitude FLU-body -> ENU-world quaternion (w, x, y, z) to FRD-body -> NED-world."""
    q = quat_multiply(quat_multiply(_Q_ENU_FROM_NED, q_enu_flu), _Q_FRD_FROM_FLU)
    return _canonical(q)


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix (body -> world) of a (w, x, y, z) quaternion; shape (..., 3, 3)."""
    w, x, y, z = np.moveaxis(_canonical(np.asarray(q, dtype=np.float64)), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(matrix: ArrayLike) -> FloatArray:
    """(w, x, y, z) quaternion with w >= 0 of a rotation matrix (body -> world), shape (3, 3)."""
    r = np.asarray(matrix, dtype=np.float64)
    trace = np.trace(r)
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return _canonical(np.array(q))


def quat_to_euler_zyx(q: ArrayLike) -> FloatArray:
    """Roll, pitch, yaw (rad; ZYX intrinsic) of a (w, x, y, z) quaternion; shape (..., 3).

    The angles refer to whatever frame pair the quaternion is in (for PX4: FRD body in NED).
    """
    w, x, y, z = np.moveaxis(_canonical(np.asarray(q, dtype=np.float64)), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_zyx_to_quat(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """(w, x, y, z) quaternion of ZYX intrinsic roll, pitch, yaw angles (rad)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return _canonical(q)


#: WGS-84 equatorial radius (m) used by the flat-earth geodetic conversions below.
EARTH_RADIUS_M = 6378137.0


def ned_to_geodetic(position_ned: ArrayLike, origin_lat_deg: float, origin_lon_deg: float,
                    origin_alt_m: float) -> tuple[float, float, float]:
    """Latitude (deg), longitude (deg) and altitude (m AMSL) of a local NED position (m).

    Flat-earth (equirectangular) approximation around the origin: accurate to millimetres
    within the few hundred metres of a flight arena.
    """
    north, east, down = np.asarray(position_ned, dtype=np.float64)
    lat = origin_lat_deg + np.degrees(north / EARTH_RADIUS_M)
    lon = origin_lon_deg + np.degrees(east / (EARTH_RADIUS_M * np.cos(np.radians(origin_lat_deg))))
    return float(lat), float(lon), float(origin_alt_m - down)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, origin_lat_deg: float,
                    origin_lon_deg: float, origin_alt_m: float) -> FloatArray:
    """Local NED position (m) of a geodetic point; inverse of :func:`ned_to_geodetic`."""
    north = np.radians(lat_deg - origin_lat_deg) * EARTH_RADIUS_M
    east = np.radians(lon_deg - origin_lon_deg) * EARTH_RADIUS_M * np.cos(
        np.radians(origin_lat_deg))
    return np.array([north, east, origin_alt_m - alt_m])


def quat_enu_flu_to_ned_frd_one(q_enu_flu: ArrayLike) -> tuple[float, float, float, float]:
    """:func:`quat_enu_flu_to_ned_frd` of a single unit quaternion, in closed form.

    Same result (w >= 0) at ~1/50 of the cost, for per-sample telemetry loops:
    q_ned_frd = q(ENU<-NED) * q * q(FRD<-FLU) = sqrt(1/2) (w + z, x + y, x - y, w - z) up to sign.
    """
    w, x, y, z = (float(c) for c in q_enu_flu)
    s = np.sqrt(0.5) if w + z >= 0.0 else -np.sqrt(0.5)
    return (s * (w + z), s * (x + y), s * (x - y), s * (w - z))
