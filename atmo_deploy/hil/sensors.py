"""Simulated sensors: IMU (noise, bias, bias random walk), mocap pose (noise, latency) and the
tilt encoder. All in the MuJoCo frames (world ENU, body FLU); conversion to PX4 frames happens
only at the MAVLink boundary.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from atmo_deploy.hil.rotations import rotate_body


@dataclass(frozen=True)
class ImuNoise:
    """IMU error model (per-sample white noise sigma, initial bias sigma, bias random walk)."""

    gyro_sigma: float = 0.003
    """rad/s, white noise per sample."""
    accel_sigma: float = 0.03
    """m/s^2, white noise per sample."""
    gyro_bias_sigma: float = 0.005
    """rad/s, initial bias per axis."""
    accel_bias_sigma: float = 0.05
    """m/s^2, initial bias per axis."""
    gyro_bias_walk: float = 1e-4
    """rad/s/sqrt(s), bias random walk."""
    accel_bias_walk: float = 1e-3
    """m/s^2/sqrt(s), bias random walk."""


@dataclass(frozen=True)
class MocapNoise:
    """Motion-capture error model (OptiTrack-like)."""

    position_sigma: float = 0.0005
    """m, per axis."""
    attitude_sigma: float = 0.0017
    """rad, per axis (small-angle rotation vector)."""


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample at ``time_s`` (vehicle time): gyro (rad/s) and specific force (m/s^2),
    both body FLU."""

    time_s: float
    gyro_flu: np.ndarray
    accel_flu: np.ndarray


@dataclass(frozen=True)
class MocapSample:
    """One mocap pose of the base taken at ``time_s``: position (m, ENU), quaternion
    (w, x, y, z, FLU -> ENU); it reaches the estimator at ``arrival_s``."""

    time_s: float
    arrival_s: float
    position_enu: np.ndarray
    quat_enu_flu: np.ndarray


class Imu:
    """A 3-axis gyro and accelerometer with white noise and random-walk biases."""

    def __init__(self, noise: ImuNoise, scale: float, rng: np.random.Generator) -> None:
        self._noise = noise
        self._scale = scale
        self._rng = rng
        self.gyro_bias = rng.normal(0.0, noise.gyro_bias_sigma * scale, 3)
        self.accel_bias = rng.normal(0.0, noise.accel_bias_sigma * scale, 3)
        self._sigmas = scale * np.repeat([noise.gyro_bias_walk, noise.accel_bias_walk,
                                          noise.gyro_sigma, noise.accel_sigma], 3)
        self._walk_dt = -1.0
        self._walk_scale = np.ones(12)

    def sample(self, time_s: float, dt: float, gyro_flu: np.ndarray,
               accel_flu: np.ndarray) -> ImuSample:
        """Measure the true rate (rad/s, FLU) and specific force (m/s^2, FLU); ``dt`` (s) is
        the time since the previous sample (for the bias walk)."""
        draws = self._rng.standard_normal(12) * (self._sigmas * self._sigma_scale(dt))
        self.gyro_bias = self.gyro_bias + draws[0:3]
        self.accel_bias = self.accel_bias + draws[3:6]
        gyro = gyro_flu + self.gyro_bias + draws[6:9]
        accel = accel_flu + self.accel_bias + draws[9:12]
        return ImuSample(time_s, gyro, accel)

    def _sigma_scale(self, dt: float) -> np.ndarray:
        if dt != self._walk_dt:
            self._walk_dt = dt
            self._walk_scale = np.repeat([math.sqrt(dt), math.sqrt(dt), 1.0, 1.0], 3)
        return self._walk_scale


class Mocap:
    """Pose of the base with noise, delivered after a fixed latency (FIFO)."""

    def __init__(self, noise: MocapNoise, scale: float, latency_s: float,
                 rng: np.random.Generator) -> None:
        self._noise = noise
        self._scale = scale
        self._latency = latency_s
        self._rng = rng
        self._queue: deque[MocapSample] = deque()

    def capture(self, time_s: float, position_enu: np.ndarray, quat_enu_flu: np.ndarray) -> None:
        """Take a pose at ``time_s`` (true position m ENU, true quaternion FLU -> ENU)."""
        n, s = self._noise, self._scale
        position = position_enu + self._rng.normal(0.0, n.position_sigma * s, 3)
        quat = rotate_body(quat_enu_flu, self._rng.normal(0.0, n.attitude_sigma * s, 3))
        self._queue.append(MocapSample(time_s, time_s + self._latency, position, quat))

    def arrived(self, now_s: float) -> list[MocapSample]:
        """Samples whose latency has elapsed by ``now_s``, oldest first."""
        out = []
        while self._queue and self._queue[0].arrival_s <= now_s + 1e-9:
            out.append(self._queue.popleft())
        return out


class TiltEncoder:
    """Arm tilt encoder: quantised angle (rad) and a rate from successive samples (rad/s)."""

    def __init__(self, resolution_rad: float = math.radians(0.1)) -> None:
        self._resolution = resolution_rad
        self._last: tuple[float, float] | None = None
        self.angle = 0.0
        self.rate = 0.0
        self.time_s = 0.0

    def sample(self, time_s: float, angle_rad: float) -> None:
        """Read the true angle (rad) at ``time_s``."""
        angle = round(angle_rad / self._resolution) * self._resolution
        if self._last is not None and time_s > self._last[0]:
            self.rate = (angle - self._last[1]) / (time_s - self._last[0])
        self._last = (time_s, angle)
        self.angle = angle
        self.time_s = time_s
