"""Every hyperparameter of ``atmo-train`` in one typed, documented config.

Defaults here are the shipped configuration. A YAML file given with ``--config`` overrides any
subset, section by section (``env``, ``reward``, ``ppo``, ``run``); unknown keys are errors.
Departures from the released environment are marked "departure" and listed in
``docs/training.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from atmo_deploy.disturbance import parse_model
from atmo_deploy.errors import AtmoError


@dataclass
class EnvConfig:
    """The morpho-transition task (units: m, s, rad unless stated)."""

    num_envs: int = 512
    """Parallel simulations in one ``mujoco.batch.Batch``."""
    episode_length_s: float = 5.0
    """Episode length (paper: 5 s at 50 Hz = 250 control steps)."""
    spawn_half_width: float = 1.0
    """Start xy uniform in [-w, w]^2 around the goal at the origin (paper: 2 m square)."""
    spawn_height: tuple[float, float] = (1.0, 2.0)
    """Start height range of the base COM above the ground."""
    spawn_roll_pitch: float = math.pi / 6
    """Start roll and pitch uniform in [-x, x]; yaw uniform in [0, 2 pi)."""
    spawn_velocity: float = 0.1
    """Start linear (m/s, world) and angular (rad/s, body) velocity uniform in [-x, x] per axis."""
    spawn_tilt: tuple[float, float] = (0.0, math.pi / 6)
    """Start tilt range."""
    initial_motor_state: str = "hover"
    """Motor filter state at reset: "hover" (departure: engaged from hover, as in flight) or
    "zero" (released code: motors spin up from 0)."""
    max_speed: float = 2.0
    """Termination: speed above this (m/s)."""
    max_distance_xy: float = 1.5
    """Termination: horizontal distance to the goal above this (m)."""
    max_height: float = 3.0
    """Termination: base higher than this (m; released code, not in the paper)."""
    max_body_rate: float = 50.0
    """Termination: body rate above this (rad/s), a guard against numerically wild states."""
    terminate_on_belly_landing: bool = True
    """Departure: the base touching the ground before any wheel ends the episode as a failure."""
    observation_noise: bool = True
    """Uniform observation noise with the paper's scales (see :mod:`atmo_deploy.contract`)."""
    max_delay_steps: int = 3
    """Length of the observation delay line (control steps); delays are clipped to it."""
    push: bool = True
    """Random disturbances on (off: no pushes unless an evaluation gives them explicitly)."""
    disturbance: str = "paper"
    """Disturbance model (:mod:`atmo_deploy.disturbance`): ``paper``, ``released-2db3e793``,
    ``released-head``, ``white``, ``bias``, ``none``, or a pulse with ``white`` and/or
    ``bias`` joined by ``+`` (``paper+bias``)."""
    bias_scale: float = 1.0
    """Multiplies every bound of the ``bias`` model (1: up to 0.81 N m roll and pitch)."""
    push_time_fraction: float = 0.8
    """``paper`` push start uniform in [0, x * episode length] (paper)."""
    push_duration_max: float = 0.2
    """``paper`` push duration uniform in [0, x] s (paper; released 2db3e793: 1.0)."""
    push_force_scale: float = 0.2
    """``paper`` push force magnitude uniform in [0, x * c_T] along a random body-frame
    direction (paper)."""
    push_moment_scale: float = 0.2
    """``paper`` push moment magnitude uniform in [0, x * c_T * c_M], random body-frame
    direction."""
    tilt_rate_min: float = -1.0
    """Lowest tilt rate fraction the action may command: -1 (paper, hardware) or 0 (released)."""
    randomize: bool = True
    """Domain randomisation of c_T, c_M, T_m, tilt rate and latency."""
    per_rotor_randomization: bool = False
    """Draw c_T and c_M per rotor instead of one value per environment (released: per env)."""
    nthread: int = 1
    """MuJoCo batch threads (1: the collection keeps one core, the overlapped update the other;
    2 suits the sequential loop on two cores)."""


@dataclass
class RewardConfig:
    """Reward term scales (per step; terms marked "dt" are already multiplied by 0.02 s).

    The first block is the deployed environment (2db3e793); the shaping block is ours.
    """

    lin_vel: float = -0.10
    """dt * |v|^2."""
    ang_vel: float = -0.30
    """dt * (w_x^2 + w_y^2), body."""
    spin: float = -0.30
    """dt * w_z^2, body."""
    action_rate: float = -0.07
    """dt * |a_t - a_{t-1}|^2 (2db3e793: -0.07, HEAD: -0.80)."""
    ground_thrust: float = -0.13
    """dt * sum motor command^2 after first wheel contact."""
    orientation: float = -0.10
    """dt * |1 - R_zz|."""
    died: float = -2.0
    """Early termination (no dt; paper -1, code -2)."""
    impulse: float = -1.0
    """dt * sum over contact blocks of |dF| * dt."""
    distance_xy: float = 0.30
    """dt * exp(-d_xy / 0.25)."""
    distance_linear: float = -0.5
    """Departure: dt * d_xy (m), so that landing off-centre keeps costing until the end (the
    exp kernel above is flat beyond about 0.5 m)."""
    descending: float = 1.5
    """dt * exp(-(v_z + target)^2 / 0.25) before contact, dt after (released 0.30; five times
    that since session 11, the braking descent: docs/training.md)."""
    descent_speed: float = 0.5
    """Target descent speed far from the ground (m/s; released 0.5)."""
    descent_slowdown: float = 0.75
    """Departure: near the ground the target is this (1/s) x base height, so the vehicle slows
    before touchdown; a large value (e.g. 1e6) gives the released constant target."""
    descent_speed_min: float = 0.25
    """Lowest target descent speed near the ground (m/s)."""
    tilt: float = 0.40
    """dt * exp(-(tilt - pi/2)^2 / tilt_width) (2db3e793: 0.40, HEAD: 0.80 times a height gate)."""
    tilt_width: float = 1.0
    """Kernel width (rad^2) of the tilt term (departure: released 0.25 is flat below 45 deg)."""
    tilt_height_gate: bool = False
    """HEAD variant: multiply the tilt term by exp(-h^2 / 0.25)."""
    contact_in_acceptance: float = 0.40
    """dt * wheel contact within the acceptance radius (0.4 m)."""
    gate_contact_on_touchdown_tilt: bool = True
    """Departure: scale the contact term by the touchdown-tilt gate, so landing early never pays."""
    touchdown_bonus: float = 16.0
    """Departure: one-shot bonus at the first wheel contact within the acceptance radius, times
    the tilt gate and the speed gate."""
    touchdown_centering: float = 0.5
    """Fraction of the bonus lost at the edge of the acceptance radius (linear in distance)."""
    no_touchdown: float = -2.0
    """Departure: penalty when the episode times out before any wheel contact (no dt)."""
    touchdown_tilt_low: float = math.radians(45.0)
    """Tilt gate: 0 at or below this touchdown tilt (rad)."""
    touchdown_tilt_high: float = math.radians(77.0)
    """Tilt gate: 1 at or above this touchdown tilt (rad)."""
    touchdown_speed_good: float = 0.55
    """Speed gate: 1 at or below this touchdown vertical speed (m/s)."""
    touchdown_speed_bad: float = 1.0
    """Speed gate: 0 at or above this touchdown vertical speed (m/s)."""


@dataclass
class PPOConfig:
    """PPO (rsl_rl ``PPO`` with ``MLPModel`` actor and critic)."""

    horizon: int = 32
    """Control steps per environment per update (released: 24)."""
    num_epochs: int = 5
    """Passes over each batch (released: 5). The sequential loop used 4; with the overlapped
    update a fifth costs no wall time, because the update hides behind the collection."""
    num_minibatches: int = 2
    """Minibatches per pass (released: 4)."""
    learning_rate: float = 1e-3
    """Initial Adam learning rate, adapted to ``desired_kl``."""
    desired_kl: float = 0.01
    """Target KL of the adaptive learning-rate schedule."""
    clip: float = 0.2
    """PPO ratio clip."""
    gamma: float = 0.99
    """Discount per control step."""
    lam: float = 0.95
    """GAE lambda."""
    value_loss_coef: float = 1.0
    """Value loss weight."""
    entropy_coef: float = 0.002
    """Entropy bonus weight."""
    max_grad_norm: float = 1.0
    """Gradient norm clip."""
    init_std: float = 0.5
    """Initial action std in raw action units (0.25 in motor-command units)."""
    actor_hidden: tuple[int, ...] = (128, 128)
    """Actor MLP hidden sizes (ELU)."""
    critic_hidden: tuple[int, ...] = (128, 128)
    """Critic MLP hidden sizes (ELU)."""
    obs_normalization: bool = True
    """Running mean/std normalisation of actor and critic inputs (exported with the policy)."""
    init_tilt_bias: float = 1.0
    """Initial bias of the tilt output (raw units: start by tilting at the full rate limit)."""
    overlap_update: bool = True
    """Run each PPO update on a second thread while the next rollout is collected by a copy of
    the policy and value function from before that update (one update of policy lag; the
    advantages are recomputed with the learner's critic, the ratio, clip and KL re-anchored at
    the learner's policy, and each advantage importance-weighted from the acting copy to the
    learner: the decoupled PPO objective). On two cores the update's wall time hides behind
    the collection (use one torch and one MuJoCo thread)."""
    overlap_weight_max: float = 2.0
    """Truncation of the overlapped loop's importance weight pi_learner / pi_acting on each
    advantage (dimensionless; only with ``overlap_update``)."""


@dataclass
class RunConfig:
    """Length, logging and evaluation of a run."""

    max_env_steps: int = 100_000_000
    """Stop after this many environment steps."""
    max_wall_time_s: float = 900.0
    """Stop after this wall time (s; the 15-minute target on a 2-core CPU)."""
    eval_interval_s: float = 60.0
    """Deterministic evaluation every this many seconds of training (time-to-quality curve)."""
    eval_interval_steps: int = 0
    """When > 0: evaluate every this many env-steps instead (a schedule that does not depend on
    the machine's speed, for runs on a loaded or niced machine)."""
    eval_episodes: int = 256
    """Episodes of each periodic evaluation (randomised, with pushes)."""
    final_eval_episodes: int = 1000
    """Episodes of the evaluation written into the bundle."""
    checkpoint_interval: int = 50
    """Save a resumable checkpoint every this many updates."""
    torch_threads: int = 1
    """torch intra-op threads (1 for the overlapped update on its own core; 2 suits the
    sequential loop on two cores)."""


@dataclass(frozen=True)
class RewardStage:
    """From PPO update ``at_update`` on, ``reward`` overrides apply (stages accumulate)."""

    at_update: int
    reward: dict[str, Any]


@dataclass
class TrainConfig:
    """The whole training configuration."""

    env: EnvConfig = field(default_factory=EnvConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    run: RunConfig = field(default_factory=RunConfig)
    stages: tuple[RewardStage, ...] = ()
    """Reward overrides that start at given PPO updates (a curriculum; none by default)."""

    def cpu_threads(self) -> int:
        """Threads a run keeps busy: the MuJoCo batch and torch one after the other, or side by
        side when the update overlaps the collection (``ppo.overlap_update``)."""
        if self.ppo.overlap_update:
            return self.env.nthread + self.run.torch_threads
        return max(self.env.nthread, self.run.torch_threads)

    def reward_at(self, update: int) -> RewardConfig:
        """The reward configuration in force at PPO update ``update``."""
        reward = self.reward
        for stage in sorted(self.stages, key=lambda s: s.at_update):
            if update >= stage.at_update:
                reward = _apply(reward, stage.reward, f"stages[{stage.at_update}].reward")
        return reward

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), for YAML and the bundle metadata."""
        def plain(value: Any) -> Any:
            if isinstance(value, tuple):
                return list(value)
            return value
        out: dict[str, Any] = {
            name: {k: plain(v) for k, v in dataclasses.asdict(getattr(self, name)).items()}
            for name in ("env", "reward", "ppo", "run")}
        out["stages"] = [{"at_update": s.at_update, "reward": dict(s.reward)}
                         for s in self.stages]
        return out


def _apply(section: Any, overrides: dict[str, Any], where: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(section)}
    values = {}
    for key, value in overrides.items():
        if key not in fields:
            raise AtmoError(f"{where}: unknown key {key!r} (known: {', '.join(fields)})")
        current = getattr(section, key)
        if isinstance(current, tuple):
            value = tuple(value)
        elif isinstance(current, bool):
            if not isinstance(value, bool):
                raise AtmoError(f"{where}.{key}: expected true/false, got {value!r}")
        elif isinstance(current, int | float) and not isinstance(value, int | float):
            raise AtmoError(f"{where}.{key}: expected a number, got {value!r}")
        elif isinstance(current, int) and isinstance(value, float) and value.is_integer():
            value = int(value)
        values[key] = value
    return dataclasses.replace(section, **values)


def _stages(data: Any, reward: RewardConfig, where: str) -> tuple[RewardStage, ...]:
    if not isinstance(data, list):
        raise AtmoError(f"{where}.stages: expected a list of {{at_update, reward}}")
    stages = []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or set(entry) != {"at_update", "reward"} \
                or not isinstance(entry["at_update"], int) or not isinstance(entry["reward"], dict):
            raise AtmoError(f"{where}.stages[{i}]: expected {{at_update: int, reward: mapping}}")
        _apply(reward, entry["reward"], f"{where}.stages[{i}].reward")  # validate keys now
        stages.append(RewardStage(entry["at_update"], dict(entry["reward"])))
    return tuple(stages)


def config_from_dict(data: dict[str, Any] | None, where: str = "config") -> TrainConfig:
    """Defaults overridden by ``data`` (sections ``env``, ``reward``, ``ppo``, ``run``)."""
    config = TrainConfig()
    if not data:
        return config
    if not isinstance(data, dict):
        raise AtmoError(f"{where}: expected a mapping of sections")
    for name, overrides in data.items():
        if name == "stages":
            config.stages = _stages(overrides, config.reward, where)
            continue
        if name not in ("env", "reward", "ppo", "run"):
            raise AtmoError(f"{where}: unknown section {name!r} (env, reward, ppo, run, "
                            "stages)")
        if not isinstance(overrides, dict):
            raise AtmoError(f"{where}.{name}: expected a mapping")
        setattr(config, name, _apply(getattr(config, name), overrides, f"{where}.{name}"))
    try:
        parse_model(config.env.disturbance)
    except AtmoError as error:
        raise AtmoError(f"{where}.env.disturbance: {error}") from error
    return config


def load_config(path: str | Path | None) -> TrainConfig:
    """Read a YAML config file (None: the defaults)."""
    if path is None:
        return TrainConfig()
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise AtmoError(f"cannot read config {path}: {error}") from error
    return config_from_dict(data, str(path))
