"""Error-state EKF (filterpy) fusing IMU propagation with delayed mocap pose updates.

State (nominal): position (m, ENU), velocity (m/s, ENU), attitude quaternion (w, x, y, z,
FLU -> ENU), accelerometer bias (m/s^2, FLU), gyro bias (rad/s, FLU). The filter covariance
lives on the 15-dimensional error state ``[dp, dv, dtheta (body), dba, dbg]`` held by a
:class:`filterpy.kalman.ExtendedKalmanFilter`.

Mocap arrives ``latency`` after it was taken, so, like PX4's EKF2, the filter runs on a delayed
time horizon: IMU samples are buffered, the filter is propagated up to a measurement's sample
time when it arrives (strapdown per sample, one covariance prediction for the interval) and
updated there, and the published estimate is the filter state carried
forward to the newest IMU sample by strapdown integration over the buffered samples (the
output predictor): each update's correction is carried to it to first order, and every
:data:`RESYNC_UPDATES` updates it is recomputed exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from atmo_deploy.hil.rotations import (
    conjugate,
    integrate_in_place,
    multiply,
    rotate_body,
    rotate_vector,
    rotation_matrix,
)
from atmo_deploy.hil.sensors import ImuNoise, ImuSample, MocapNoise, MocapSample

_H = np.zeros((6, 15))
_H[0:3, 0:3] = np.eye(3)
_H[3:6, 6:9] = np.eye(3)
_ZEROS6 = np.zeros((6, 1))
_IDENTITY3 = np.eye(3)

#: Every this many updates the output predictor is recomputed exactly from the horizon state
#: (in between it receives each correction to first order).
RESYNC_UPDATES = 10
#: Longest the filter horizon may lag the newest IMU sample (s); older samples are fused blind.
MAX_HORIZON_LAG_S = 0.1


@dataclass
class NavState:
    """A navigation state at ``time_s`` (vehicle time, s); frames as in the module docstring."""

    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    quat: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: np.ndarray

    def copy(self) -> NavState:
        """A deep copy."""
        return NavState(self.time_s, self.position.copy(), self.velocity.copy(),
                        self.quat.copy(), self.accel_bias.copy(), self.gyro_bias.copy())


@dataclass(frozen=True)
class Estimate:
    """What the estimator publishes: the output-predictor state plus body rates and variances.

    ``rates_flu`` (rad/s, body FLU) is the newest gyro sample minus the estimated bias;
    ``position_var``, ``velocity_var`` (m^2, (m/s)^2, ENU axes) and ``attitude_var`` (rad^2,
    body axes) are the filter's diagonal variances.
    """

    time_s: float
    position_enu: np.ndarray
    velocity_enu: np.ndarray
    quat_enu_flu: np.ndarray
    rates_flu: np.ndarray
    position_var: np.ndarray
    velocity_var: np.ndarray
    attitude_var: np.ndarray
    ready: bool
    reset_counter: int


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _strapdown(state: NavState, sample: ImuSample, gravity: np.ndarray) -> None:
    """Advance ``state`` in place to ``sample.time_s`` with one IMU sample."""
    dt = sample.time_s - state.time_s
    if dt <= 0.0:
        return
    accel_world = rotate_vector(state.quat, sample.accel_flu - state.accel_bias) + gravity
    state.position += (state.velocity + (0.5 * dt) * accel_world) * dt
    state.velocity += accel_world * dt
    integrate_in_place(state.quat, sample.gyro_flu - state.gyro_bias, dt)
    state.time_s = sample.time_s


class PoseEkf:
    """IMU + mocap estimator for the base of the vehicle.

    Args:
        gravity: magnitude of gravity (m/s^2), from the vehicle.
        imu_noise: the IMU error model the filter assumes.
        mocap_noise: the mocap error model the filter assumes.
        noise_scale: the scenario's scale on every sigma (the filter is told the truth).
    """

    READY_UPDATES = 50
    READY_POSITION_STD_M = 0.05
    READY_ATTITUDE_STD_RAD = math.radians(3.0)
    STALE_AFTER_S = 0.5

    def __init__(self, gravity: float, imu_noise: ImuNoise, mocap_noise: MocapNoise,
                 noise_scale: float = 1.0) -> None:
        self._gravity = np.array([0.0, 0.0, -gravity])
        scale = max(noise_scale, 1e-3)
        self._imu_noise = imu_noise
        self._scale = scale
        self._filter = ExtendedKalmanFilter(dim_x=15, dim_z=6)
        pos_sigma = mocap_noise.position_sigma * scale
        att_sigma = mocap_noise.attitude_sigma * scale
        self._filter.R = np.diag([pos_sigma**2] * 3 + [att_sigma**2] * 3)
        n = imu_noise
        self._process_noise = np.diag(  # continuous-time spectral densities
            [1e-8] * 3 + [(n.accel_sigma * scale) ** 2] * 3 + [(n.gyro_sigma * scale) ** 2] * 3
            + [(n.accel_bias_walk * scale) ** 2] * 3 + [(n.gyro_bias_walk * scale) ** 2] * 3)
        self._state: NavState | None = None
        self._jacobian = np.eye(15)  # blocks rewritten at every prediction
        self._output: NavState | None = None
        self._buffer: deque[ImuSample] = deque()
        self._last_gyro = np.zeros(3)
        self._updates = 0
        self._last_update_s = -math.inf
        self._reset_counter = 0

    @property
    def initialised(self) -> bool:
        """True once the first mocap sample has set the state."""
        return self._state is not None

    def add_imu(self, sample: ImuSample) -> None:
        """Buffer an IMU sample and carry the output predictor forward to it."""
        self._last_gyro = sample.gyro_flu
        if self._state is None:
            return
        self._buffer.append(sample)
        stale = []
        while self._buffer and sample.time_s - self._buffer[0].time_s > MAX_HORIZON_LAG_S:
            stale.append(self._buffer.popleft())
        self._advance_horizon(stale)
        _strapdown(self._output, sample, self._gravity)

    def add_mocap(self, sample: MocapSample) -> None:
        """Fuse a mocap pose at its sample time (older than the filter horizon: dropped)."""
        if self._state is None:
            self._initialise(sample)
            return
        if sample.time_s < self._state.time_s:
            return
        due = []
        while self._buffer and self._buffer[0].time_s <= sample.time_s + 1e-9:
            due.append(self._buffer.popleft())
        self._advance_horizon(due)
        correction = self._update(sample)
        if self._updates % RESYNC_UPDATES == 0:
            self._rebuild_output()
        else:
            self._correct_output(correction)

    def estimate(self, now_s: float) -> Estimate | None:
        """The current estimate at vehicle time ``now_s``, or None before the first mocap."""
        if self._state is None or self._output is None:
            return None
        out = self._output
        diag = np.diag(self._filter.P)
        return Estimate(
            time_s=out.time_s,
            position_enu=out.position.copy(),
            velocity_enu=out.velocity.copy(),
            quat_enu_flu=out.quat.copy(),
            rates_flu=self._last_gyro - out.gyro_bias,
            position_var=diag[0:3].copy(),
            velocity_var=diag[3:6].copy(),
            attitude_var=diag[6:9].copy(),
            ready=self._is_ready(now_s, diag),
            reset_counter=self._reset_counter,
        )

    def _is_ready(self, now_s: float, diag: np.ndarray) -> bool:
        return (self._updates >= self.READY_UPDATES
                and now_s - self._last_update_s <= self.STALE_AFTER_S
                and math.sqrt(float(diag[0:3].max())) < self.READY_POSITION_STD_M
                and math.sqrt(float(diag[6:9].max())) < self.READY_ATTITUDE_STD_RAD)

    def _initialise(self, sample: MocapSample) -> None:
        n = self._imu_noise
        self._state = NavState(sample.time_s, sample.position_enu.copy(), np.zeros(3),
                               sample.quat_enu_flu.copy(), np.zeros(3), np.zeros(3))
        s = self._scale
        self._filter.x = np.zeros((15, 1))
        self._filter.P = np.diag(
            [0.01**2] * 3 + [0.5**2] * 3 + [math.radians(2.0) ** 2] * 3
            + [(3 * n.accel_bias_sigma * s) ** 2] * 3 + [(3 * n.gyro_bias_sigma * s) ** 2] * 3)
        self._buffer.clear()
        self._rebuild_output()
        self._last_update_s = sample.time_s
        self._reset_counter += 1

    def _advance_horizon(self, samples: list[ImuSample]) -> None:
        """Carry the filter state through ``samples``: strapdown per sample, and one covariance
        prediction over the whole interval with the mean rate and specific force (as EKF2
        down-samples the IMU for its covariance prediction)."""
        if not samples:
            return
        state = self._state
        start_s = state.time_s
        rotation = rotation_matrix(state.quat)
        accel = np.zeros(3)
        gyro = np.zeros(3)
        for sample in samples:
            accel += sample.accel_flu
            gyro += sample.gyro_flu
            _strapdown(state, sample, self._gravity)
        dt = state.time_s - start_s
        if dt <= 0.0:
            return
        accel = accel / len(samples) - state.accel_bias
        gyro = gyro / len(samples) - state.gyro_bias
        jacobian = self._jacobian
        jacobian[0:3, 3:6] = _IDENTITY3 * dt
        jacobian[3:6, 6:9] = -rotation @ _skew(accel) * dt
        jacobian[3:6, 9:12] = -rotation * dt
        jacobian[6:9, 6:9] = _IDENTITY3 - _skew(gyro) * dt
        jacobian[6:9, 12:15] = -_IDENTITY3 * dt
        self._filter.F = jacobian
        self._filter.Q = self._process_noise * dt
        self._filter.predict()

    def _update(self, sample: MocapSample) -> np.ndarray:
        state = self._state
        error_quat = multiply(conjugate(state.quat), sample.quat_enu_flu)
        if error_quat[0] < 0.0:
            error_quat = -error_quat
        residual = np.concatenate([sample.position_enu - state.position,
                                   2.0 * error_quat[1:4]]).reshape(6, 1)
        self._filter.x = np.zeros((15, 1))
        self._filter.update(residual, lambda _x: _H, lambda _x: _ZEROS6)
        correction = self._filter.x.ravel()
        state.position += correction[0:3]
        state.velocity += correction[3:6]
        state.quat = rotate_body(state.quat, correction[6:9])
        state.accel_bias += correction[9:12]
        state.gyro_bias += correction[12:15]
        self._filter.x = np.zeros((15, 1))
        self._updates += 1
        self._last_update_s = sample.time_s
        return correction

    def _correct_output(self, correction: np.ndarray) -> None:
        """Carry an update's correction to the output predictor to first order: the position
        also moves by the velocity correction times the output's lead over the horizon."""
        output, state = self._output, self._state
        lead = output.time_s - state.time_s
        output.position += correction[0:3] + correction[3:6] * lead
        output.velocity += correction[3:6]
        output.quat = rotate_body(output.quat, correction[6:9])
        output.accel_bias = state.accel_bias.copy()
        output.gyro_bias = state.gyro_bias.copy()

    def _rebuild_output(self) -> None:
        output = self._state.copy()
        for sample in self._buffer:
            _strapdown(output, sample, self._gravity)
        self._output = output
