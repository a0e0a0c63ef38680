"""The one observation/action contract between a trained policy and whoever flies it.

Training (:mod:`atmo_deploy.train.env`), evaluation and the runtime (``atmo-deploy fly``,
through :class:`atmo_deploy.policy.RLController`) build the policy's input and read its output
only through this module, so a policy trained here sees the same numbers in flight.

Layout ``atmo-obs-v1`` (69 float32 values, all in the model's frames, world ENU z up, body FLU):

======  ==================  ===================================  =======  ===========
slice   field               frame                                unit     noise U(±s)
======  ==================  ===================================  =======  ===========
0:3     goal_minus_position world ENU (goal - base COM)          m        0.005
3:12    rotation_matrix     body FLU -> world ENU, row-major     1        0.005
12:15   velocity            base COM linear velocity, world ENU  m/s      0.035
15:18   rates               base angular velocity, body FLU      rad/s    0.035
18:19   tilt                arm tilt (0 quadrotor, pi/2 drive)   rad      0.018
19:69   action_history      last 10 clipped raw actions (5 each) 1        none
======  ==================  ===================================  =======  ===========

The action history is most recent first: slots 19:24 hold the action applied during the
control period that ends at this observation. After a reset it holds :data:`RESET_ACTION`
(all zeros, i.e. motors at 0.5 ~ hover and no tilt motion; the released code used ones).
The state part of the observation is taken from the vehicle with the estimate's latency (in
training: ``observation_delay`` steps old); the action history is never delayed, because the
controller knows what it sent.

Actions: the network outputs a raw vector ``a`` of 5 values; :func:`clip_action` clips it to
[-1, 1] and :func:`map_action` turns it into commands: motors ``(a[0:4] + 1) / 2`` in [0, 1]
(PX4 order FR, RL, FL, RR, normalised thrust command; the older rsl_rl mapping of the released
repository) and the tilt rate ``a[4]`` in [-1, 1] as a fraction of the tilt rate limit
(+ = towards drive). The released code passes a sigmoid mean and only lets tilt increase
([0, 1]); here tilt may also decrease (the paper's u in [-1, 1] and what the hardware tilt
node accepts); training can restrict it to [0, 1] with ``tilt_rate_min = 0`` recorded in the
bundle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LAYOUT = "atmo-obs-v1"
LAYOUT_VERSION = 1
HISTORY_LENGTH = 10
ACTION_SIZE = 5
STATE_SIZE = 19
OBS_SIZE = STATE_SIZE + HISTORY_LENGTH * ACTION_SIZE  # 69
NUM_MOTORS = 4
RESET_ACTION = np.zeros(ACTION_SIZE)


@dataclass(frozen=True)
class Field:
    """One field of the observation vector.

    Attributes:
        name: field name.
        start, stop: slice of the observation vector.
        frame: frame or meaning of the values.
        unit: physical unit.
        noise: half-width of the uniform training noise (unit of the field).
    """

    name: str
    start: int
    stop: int
    frame: str
    unit: str
    noise: float

    @property
    def slice(self) -> slice:
        """The field's slice of the observation vector."""
        return slice(self.start, self.stop)


FIELDS: tuple[Field, ...] = (
    Field("goal_minus_position", 0, 3, "world ENU, goal - base COM", "m", 0.005),
    Field("rotation_matrix", 3, 12, "body FLU -> world ENU, row-major", "1", 0.005),
    Field("velocity", 12, 15, "world ENU, base COM", "m/s", 0.035),
    Field("rates", 15, 18, "body FLU", "rad/s", 0.035),
    Field("tilt", 18, 19, "arm tilt, 0 = quadrotor, pi/2 = drive", "rad", 0.018),
    Field("action_history", 19, 69, "raw clipped actions, most recent first", "1", 0.0),
)
FIELD = {f.name: f for f in FIELDS}

ACTION_MAPPING = {
    "clip": [-1.0, 1.0],
    "motors": "clip((a[0:4] + 1) / 2, 0, 1), PX4 order FR, RL, FL, RR, normalised thrust",
    "tilt_rate": "clip(a[4], tilt_rate_min, 1), fraction of the tilt rate limit, + = to drive",
}


def noise_scale() -> np.ndarray:
    """Half-width of the uniform observation noise per slot, (69,) (paper appendix)."""
    scale = np.zeros(OBS_SIZE)
    for f in FIELDS:
        scale[f.slice] = f.noise
    return scale


def build_state(goal_minus_position_enu: np.ndarray, rotation_matrix_flu_to_enu: np.ndarray,
                velocity_enu: np.ndarray, rates_flu: np.ndarray,
                tilt_rad: np.ndarray) -> np.ndarray:
    """The state part (slots 0:19) of the observation, (N, 19) float64.

    Args:
        goal_minus_position_enu: (N, 3) goal - base COM position (m, world ENU).
        rotation_matrix_flu_to_enu: (N, 3, 3) body FLU -> world ENU rotation.
        velocity_enu: (N, 3) base linear velocity (m/s, world ENU).
        rates_flu: (N, 3) body angular velocity (rad/s, body FLU).
        tilt_rad: (N,) arm tilt (rad).
    """
    n = np.shape(tilt_rad)[0]
    return np.concatenate([
        np.reshape(goal_minus_position_enu, (n, 3)),
        np.reshape(rotation_matrix_flu_to_enu, (n, 9)),
        np.reshape(velocity_enu, (n, 3)),
        np.reshape(rates_flu, (n, 3)),
        np.reshape(tilt_rad, (n, 1)),
    ], axis=1)


def build_observation(goal_minus_position_enu: np.ndarray, rotation_matrix_flu_to_enu: np.ndarray,
                      velocity_enu: np.ndarray, rates_flu: np.ndarray, tilt_rad: np.ndarray,
                      action_history: np.ndarray) -> np.ndarray:
    """The policy observation, (N, 69) float32; arguments as :func:`build_state` plus
    ``action_history`` (N, 10, 5) or (N, 50), most recent first."""
    state = build_state(goal_minus_position_enu, rotation_matrix_flu_to_enu, velocity_enu,
                        rates_flu, tilt_rad)
    return join_observation(state, action_history)


def join_observation(state: np.ndarray, action_history: np.ndarray) -> np.ndarray:
    """Concatenate a (N, 19) state block and a (N, 10, 5) history into (N, 69) float32."""
    n = state.shape[0]
    history = np.reshape(action_history, (n, HISTORY_LENGTH * ACTION_SIZE))
    return np.concatenate([state, history], axis=1).astype(np.float32)


def clip_action(raw_action: np.ndarray) -> np.ndarray:
    """The raw network output clipped to [-1, 1] (what the history stores), (..., 5)."""
    return np.clip(np.asarray(raw_action, dtype=float), -1.0, 1.0)


def map_action(raw_action: np.ndarray, tilt_rate_min: float = -1.0
               ) -> tuple[np.ndarray, np.ndarray]:
    """Turn raw actions (..., 5) into (motor commands (..., 4) in [0, 1], tilt rate (...,)).

    Args:
        raw_action: network output; clipped to [-1, 1] first.
        tilt_rate_min: lowest tilt rate fraction allowed (-1 here, 0 in the released code).

    Returns:
        Normalised thrust commands (PX4 order) and the tilt rate as a fraction of the limit.
    """
    action = clip_action(raw_action)
    motors = np.clip((action[..., :NUM_MOTORS] + 1.0) / 2.0, 0.0, 1.0)
    tilt_rate = np.clip(action[..., NUM_MOTORS], tilt_rate_min, 1.0)
    return motors, tilt_rate


class ActionHistory:
    """The last :data:`HISTORY_LENGTH` clipped raw actions of N vehicles, most recent first."""

    def __init__(self, num: int = 1) -> None:
        self.values = np.zeros((num, HISTORY_LENGTH, ACTION_SIZE))
        self.reset()

    def reset(self, ids: np.ndarray | None = None) -> None:
        """Fill the history of ``ids`` (all when None) with :data:`RESET_ACTION`."""
        if ids is None:
            self.values[:] = RESET_ACTION
        else:
            self.values[ids] = RESET_ACTION

    def push(self, raw_action: np.ndarray) -> None:
        """Record the action (N, 5) just sent (clipped to [-1, 1]) as the most recent."""
        self.values[:, 1:] = self.values[:, :-1]
        self.values[:, 0] = clip_action(raw_action)

    @property
    def last(self) -> np.ndarray:
        """The most recent action, (N, 5)."""
        return self.values[:, 0]

    def flat(self) -> np.ndarray:
        """The history as observation slots 19:69, (N, 50)."""
        return self.values.reshape(self.values.shape[0], HISTORY_LENGTH * ACTION_SIZE)
