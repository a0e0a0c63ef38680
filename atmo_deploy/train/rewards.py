"""Reward terms of the morpho-transition task, one function each.

Every term maps a :class:`RewardInputs` (arrays over N environments, world ENU / body FLU) to an
(N,) array *before* its scale; :func:`compute_rewards` multiplies by the scales of
:class:`~atmo_deploy.train.config.RewardConfig` and returns each scaled term by name, so the
training log shows the reward term by term (``reward/<name>``). Terms marked "dt" include the
control period, as in the released environment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from atmo_deploy.landing import SUCCESS_RADIUS_M
from atmo_deploy.train.config import RewardConfig


@dataclass(frozen=True)
class RewardInputs:
    """What the reward sees after one control step (arrays of shape (N,) unless stated).

    Attributes:
        dt: control period (s).
        velocity_enu: (N, 3) base linear velocity (m/s, world).
        rates_flu: (N, 3) body angular velocity (rad/s, body).
        action: (N, 5) clipped raw action of this step.
        previous_action: (N, 5) clipped raw action of the step before.
        motors: (N, 4) motor commands of this step in [0, 1].
        rotation_zz: world z component of the body z axis (1 = level).
        height: base COM height above the ground (m).
        distance_xy: horizontal distance to the goal (m).
        tilt_rad: arm tilt (rad).
        wheel_contact: any wheel touches the ground now.
        first_contact: a wheel has touched the ground in this episode (latched, this step included).
        touchdown_now: the first wheel contact happened in this step.
        touchdown_tilt_rad: tilt at the first wheel contact (rad; 0 before it).
        touchdown_speed: downward vertical speed before the first wheel contact (m/s; 0 before).
        touchdown_distance: horizontal distance to the goal at the first wheel contact (m).
        contact_force_change: sum over contact blocks of |F_t - F_{t-1}| (N).
        died: the episode terminated early in this step.
        timed_out: the episode reached its time limit in this step.
    """

    dt: float
    velocity_enu: np.ndarray
    rates_flu: np.ndarray
    action: np.ndarray
    previous_action: np.ndarray
    motors: np.ndarray
    rotation_zz: np.ndarray
    height: np.ndarray
    distance_xy: np.ndarray
    tilt_rad: np.ndarray
    wheel_contact: np.ndarray
    first_contact: np.ndarray
    touchdown_now: np.ndarray
    touchdown_tilt_rad: np.ndarray
    touchdown_speed: np.ndarray
    touchdown_distance: np.ndarray
    contact_force_change: np.ndarray
    died: np.ndarray
    timed_out: np.ndarray


def lin_vel(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * |v|^2 (m^2/s^2)."""
    return x.dt * np.sum(x.velocity_enu**2, axis=1)


def ang_vel(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * (w_x^2 + w_y^2), body rates (rad^2/s^2)."""
    return x.dt * np.sum(x.rates_flu[:, :2] ** 2, axis=1)


def spin(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * w_z^2, body yaw rate (rad^2/s^2)."""
    return x.dt * x.rates_flu[:, 2] ** 2


def action_rate(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * |a_t - a_{t-1}|^2 over all 5 raw actions."""
    return x.dt * np.sum((x.action - x.previous_action) ** 2, axis=1)


def ground_thrust(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * sum of squared motor commands once the wheels have touched down."""
    return x.dt * np.sum(x.motors**2, axis=1) * x.first_contact


def orientation(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * |1 - R_zz| (0 when level)."""
    return x.dt * np.abs(1.0 - x.rotation_zz)


def died(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """1 when the episode terminated early (no dt)."""
    return x.died.astype(float)


def impulse(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * (change of contact force over one step) * dt, the released contact-impulse term."""
    return x.dt * x.contact_force_change * x.dt


def distance_xy(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * exp(-d_xy / 0.25 m)."""
    return x.dt * np.exp(-x.distance_xy / 0.25)


def distance_linear(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * d_xy (m): a pull towards the goal that never flattens out (the exp kernel does)."""
    return x.dt * x.distance_xy


def descent_target(height: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """Target descent speed (m/s, positive down): ``descent_speed``, slowed near the ground to
    ``descent_slowdown`` x height but not below ``descent_speed_min`` (released: 0.5 always)."""
    return np.clip(cfg.descent_slowdown * height, cfg.descent_speed_min, cfg.descent_speed)


def descending(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * exp(-(v_z + target)^2 / 0.25) before the first contact, dt after."""
    vz = x.velocity_enu[:, 2]
    target = descent_target(x.height, cfg)
    return x.dt * np.exp(-((vz + target) ** 2) * ~x.first_contact / 0.25)


def tilt(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * exp(-(tilt - pi/2)^2 / tilt_width), optionally times exp(-h^2 / 0.25) (HEAD)."""
    value = np.exp(-((x.tilt_rad - np.pi / 2) ** 2) / cfg.tilt_width)
    if cfg.tilt_height_gate:
        value = value * np.exp(-(x.height**2) / 0.25)
    return x.dt * value


def touchdown_tilt_gate(tilt_rad: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """0 below ``touchdown_tilt_low``, 1 above ``touchdown_tilt_high``, linear between."""
    span = cfg.touchdown_tilt_high - cfg.touchdown_tilt_low
    return np.clip((tilt_rad - cfg.touchdown_tilt_low) / span, 0.0, 1.0)


def touchdown_speed_gate(speed: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    """1 at or below ``touchdown_speed_good``, 0 at or above ``touchdown_speed_bad``."""
    span = cfg.touchdown_speed_bad - cfg.touchdown_speed_good
    return np.clip((cfg.touchdown_speed_bad - speed) / span, 0.0, 1.0)


def contact_in_acceptance(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """dt * wheel contact within the acceptance radius; optionally times the touchdown-tilt gate
    (the tilt of the *first* contact, so an early low-tilt touchdown never pays)."""
    value = (x.wheel_contact & (x.distance_xy < SUCCESS_RADIUS_M)).astype(float)
    if cfg.gate_contact_on_touchdown_tilt:
        value = value * touchdown_tilt_gate(x.touchdown_tilt_rad, cfg)
    return x.dt * value


def touchdown_bonus(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """At the first wheel contact within the radius: tilt gate * speed gate * centring, where
    centring falls linearly from 1 at the goal to 1 - ``touchdown_centering`` at the radius
    (no dt)."""
    inside = x.touchdown_now & (x.touchdown_distance < SUCCESS_RADIUS_M)
    centring = 1.0 - cfg.touchdown_centering * x.touchdown_distance / SUCCESS_RADIUS_M
    return inside * centring * touchdown_tilt_gate(x.touchdown_tilt_rad, cfg) \
        * touchdown_speed_gate(x.touchdown_speed, cfg)


def no_touchdown(x: RewardInputs, cfg: RewardConfig) -> np.ndarray:
    """1 when the time limit comes before any wheel has touched the ground (no dt)."""
    return (x.timed_out & ~x.first_contact).astype(float)


TERMS: dict[str, Callable[[RewardInputs, RewardConfig], np.ndarray]] = {
    "lin_vel": lin_vel,
    "ang_vel": ang_vel,
    "spin": spin,
    "action_rate": action_rate,
    "ground_thrust": ground_thrust,
    "orientation": orientation,
    "died": died,
    "impulse": impulse,
    "distance_xy": distance_xy,
    "distance_linear": distance_linear,
    "descending": descending,
    "tilt": tilt,
    "contact_in_acceptance": contact_in_acceptance,
    "touchdown_bonus": touchdown_bonus,
    "no_touchdown": no_touchdown,
}


def compute_rewards(x: RewardInputs, cfg: RewardConfig) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Total reward (N,) and each scaled term by name."""
    terms = {name: getattr(cfg, name) * fn(x, cfg) for name, fn in TERMS.items()
             if getattr(cfg, name) != 0.0}
    total = np.sum(list(terms.values()), axis=0) if terms else np.zeros_like(x.height)
    return total, terms
