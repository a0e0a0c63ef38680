"""The morpho-transition task on MuJoCo's batched stepping: N ATMOs in one ``mujoco.batch``.

Contract (rsl_rl ``VecEnv`` style, numpy inside; :mod:`atmo_deploy.train.runner` wraps it):

- :meth:`AtmoEnv.sample_episodes` draws :class:`EpisodeSpec` rows (start state, push, physical
  parameters) from the config; :meth:`AtmoEnv.reset` writes given rows into given simulations,
  so the evaluator can set every episode itself.
- :meth:`AtmoEnv.step` takes raw actions (N, 5), applies them for one control period
  (``control_substeps`` physics steps), and returns a :class:`Step`: policy observation
  (N, 69, layout :data:`atmo_deploy.contract.LAYOUT`), critic observation, reward, terminated
  (early termination, a failure), truncated (time limit), reward terms by name, and the
  landing signals of the step. Environments that ended are reset in the same call when
  ``auto_reset`` is true (their observation is then the new episode's first one).

Frames: world ENU (z up, ground at z = 0), body FLU; the goal is at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from mujoco import batch as mjbatch

from atmo_deploy import contract
from atmo_deploy.disturbance import (
    Disturbance,
    DisturbanceModel,
    Pulses,
    paper_pulse,
    parse_model,
)
from atmo_deploy.frames import euler_zyx_to_quat, quat_to_matrix
from atmo_deploy.train.config import EnvConfig, RewardConfig
from atmo_deploy.train.domain import DomainRanges, DomainSample, nominal_ranges, sample_domain
from atmo_deploy.train.rewards import RewardInputs, compute_rewards
from atmo_deploy.vehicle import NUM_ROTORS, ModelIndex, Vehicle, load_model, static_hover_trim

PRIVILEGED_SIZE = 22
CRITIC_OBS_SIZE = contract.STATE_SIZE + contract.HISTORY_LENGTH * contract.ACTION_SIZE \
    + PRIVILEGED_SIZE


@dataclass
class EpisodeSpec:
    """Everything that defines an episode, arrays with a leading axis of n.

    Attributes:
        position_enu: (n, 3) start position of the base COM (m).
        quat_enu_flu: (n, 4) start attitude (w, x, y, z).
        velocity_enu: (n, 3) start linear velocity (m/s, world).
        rates_flu: (n, 3) start body rates (rad/s).
        tilt_rad: (n,) start tilt (rad).
        motor_state: (n, 4) start motor filter state (normalised command, PX4 order).
        goal_enu: (n, 3) landing goal (m; z = 0).
        push_force_flu: (n, 3) push force (N, body frame).
        push_moment_flu: (n, 3) push moment (N m, body frame).
        push_start_s: (n,) push start time (s).
        push_duration_s: (n,) push duration (s; 0 = no push).
        domain: physical parameters of each episode.
    """

    position_enu: np.ndarray
    quat_enu_flu: np.ndarray
    velocity_enu: np.ndarray
    rates_flu: np.ndarray
    tilt_rad: np.ndarray
    motor_state: np.ndarray
    goal_enu: np.ndarray
    push_force_flu: np.ndarray
    push_moment_flu: np.ndarray
    push_start_s: np.ndarray
    push_duration_s: np.ndarray
    domain: DomainSample

    def __len__(self) -> int:
        return int(self.tilt_rad.shape[0])

    def take(self, rows: np.ndarray) -> EpisodeSpec:
        """The sub-spec of ``rows``."""
        values = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, DomainSample):
                values[f.name] = DomainSample(**{g.name: getattr(value, g.name)[rows]
                                                 for g in fields(value)})
            else:
                values[f.name] = value[rows]
        return EpisodeSpec(**values)


@dataclass
class Step:
    """Result of one control step (arrays over all N environments).

    Attributes:
        policy_obs: (N, 69) float32, delayed and noisy (contract layout).
        critic_obs: (N, CRITIC_OBS_SIZE) float32, undelayed, noise-free, with privileged values.
        reward: (N,) total reward.
        terminated: (N,) early termination (failure).
        truncated: (N,) time limit reached.
        terms: scaled reward terms by name, (N,) each.
        wheel_contact, base_contact: (N,) ground contact of any wheel / of the base.
        tilt_rad, vertical_velocity, distance_xy: (N,) at the end of the step (before a reset).
        height_m: (N,) base height (m, ENU z) at the end of the step (before a reset).
        time_s: (N,) episode time at the end of the step (s).
        first_contact: (N,) a wheel has touched down in this episode (before a reset).
        touchdown_tilt_rad, touchdown_speed, touchdown_distance: (N,) at the first wheel
            contact (rad, m/s down, m; 0 before it).
    """

    policy_obs: np.ndarray
    critic_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    terms: dict[str, np.ndarray]
    wheel_contact: np.ndarray
    base_contact: np.ndarray
    tilt_rad: np.ndarray
    vertical_velocity: np.ndarray
    distance_xy: np.ndarray
    height_m: np.ndarray
    time_s: np.ndarray
    first_contact: np.ndarray
    touchdown_tilt_rad: np.ndarray
    touchdown_speed: np.ndarray
    touchdown_distance: np.ndarray


def disturbance_model(config: EnvConfig) -> DisturbanceModel:
    """The model ``config.disturbance`` names, ``paper`` with the ``push_*`` numbers; with
    ``push`` off, its given-pulses case (pulses drawn with zero duration, nothing per step)."""
    paper = paper_pulse(config.push_time_fraction * config.episode_length_s,
                        config.push_duration_max, config.push_force_scale,
                        config.push_moment_scale)
    model = parse_model(config.disturbance, paper, config.bias_scale)
    return model if config.push else model.given()


class AtmoEnv:
    """N morpho-transition episodes stepped together by ``mujoco.batch.Batch``."""

    def __init__(self, vehicle: Vehicle, config: EnvConfig, reward: RewardConfig,
                 ranges: DomainRanges, seed: int = 0,
                 disturbance: DisturbanceModel | None = None) -> None:
        """``disturbance`` overrides the model named by ``config`` (the evaluator passes
        :meth:`DisturbanceModel.given` for explicit pushes)."""
        self.vehicle = vehicle
        self.config = config
        self.reward_config = reward
        self.ranges = ranges
        self.num_envs = n = config.num_envs
        self.rng = np.random.default_rng(seed)
        self.dt = vehicle.simulation.control_period
        self.substeps = vehicle.control_substeps
        self.max_steps = round(config.episode_length_s / self.dt)
        self.model = load_model(vehicle)
        self.index = ix = ModelIndex.of(self.model)
        self.batch = mjbatch.Batch(self.model, n, nthread=config.nthread, persistent=True)
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._act = self.batch.bind("act")
        self._ctrl = self.batch.bind("ctrl")
        self._xfrc = self.batch.bind("xfrc_applied")
        self._sensordata = self.batch.bind("sensordata")
        self._gain = self.batch.expand("actuator_gainprm")
        self._gear = self.batch.expand("actuator_gear")
        self._dynprm = self.batch.expand("actuator_dynprm")
        self._actrange = self.batch.expand("actuator_actrange")
        self._motors = np.asarray(ix.motor_actuators)
        self._yaw_sign = np.sign(self.model.actuator_gear[self._motors, 5])
        self._servo_stiffness = -float(self.model.actuator_biasprm[ix.tilt_actuator, 1])
        self._hover = static_hover_trim(self.model, 0.0) * vehicle.effective_thrust_coefficient
        self._noise = contract.noise_scale()[: contract.STATE_SIZE]
        self.thrust_scale = float(np.mean(vehicle.rotors.thrust_coefficient))
        self.moment_scale = float(np.mean(vehicle.rotors.moment_coefficient))
        self.disturbance = Disturbance(disturbance or disturbance_model(config), n,
                                       self.thrust_scale, self.moment_scale,
                                       config.episode_length_s)
        # Per-environment episode state.
        self.spec = self.sample_episodes(n)
        self.steps = np.zeros(n, dtype=int)
        self.history = contract.ActionHistory(n)
        self.frames = np.zeros((config.max_delay_steps + 1, n, contract.STATE_SIZE))
        self.first_contact = np.zeros(n, dtype=bool)
        self.touchdown_tilt = np.zeros(n)
        self.touchdown_speed = np.zeros(n)
        self.touchdown_distance = np.zeros(n)
        self.previous_descent = np.zeros(n)
        self.contact_force = np.zeros((n, NUM_ROTORS + 1, 3))
        self.impulse = np.zeros(n)
        self._policy_obs = np.zeros((n, contract.OBS_SIZE), dtype=np.float32)
        self._critic_obs = np.zeros((n, CRITIC_OBS_SIZE), dtype=np.float32)
        self.reset(np.arange(n), self.spec)

    # ----------------------------------------------------------------------------- episodes

    def sample_episodes(self, n: int) -> EpisodeSpec:
        """Draw n episodes from the task distribution (start state, push, parameters)."""
        cfg, rng = self.config, self.rng
        w = cfg.spawn_half_width
        position = np.column_stack([rng.uniform(-w, w, n), rng.uniform(-w, w, n),
                                    rng.uniform(*cfg.spawn_height, n)])
        rp = cfg.spawn_roll_pitch
        quat = euler_zyx_to_quat(rng.uniform(-rp, rp, n), rng.uniform(-rp, rp, n),
                                 rng.uniform(0.0, 2 * np.pi, n))
        tilt = rng.uniform(*cfg.spawn_tilt, n)
        domain = sample_domain(rng, self.ranges if cfg.randomize else nominal_ranges(self.ranges),
                               self.vehicle, n, cfg.per_rotor_randomization, self.dt,
                               cfg.max_delay_steps)
        motor = self.initial_motor_state(domain.thrust_coefficient, tilt)
        velocity = rng.uniform(-cfg.spawn_velocity, cfg.spawn_velocity, (n, 3))
        rates = rng.uniform(-cfg.spawn_velocity, cfg.spawn_velocity, (n, 3))
        pulses = self.disturbance.sample(rng, n, enabled=cfg.push)
        return EpisodeSpec(
            position_enu=position,
            quat_enu_flu=quat,
            velocity_enu=velocity,
            rates_flu=rates,
            tilt_rad=tilt,
            motor_state=motor,
            goal_enu=np.zeros((n, 3)),
            push_force_flu=pulses.force_flu,
            push_moment_flu=pulses.moment_flu,
            push_start_s=pulses.start_s,
            push_duration_s=pulses.duration_s,
            domain=domain,
        )

    def initial_motor_state(self, thrust_coefficient: np.ndarray, tilt_rad: np.ndarray
                            ) -> np.ndarray:
        """Motor filter state (n, 4) at reset: the level hover trim for the episode's c_T
        (n, 4) at tilt (n,) with ``initial_motor_state = "hover"``, else zeros."""
        if self.config.initial_motor_state != "hover":
            return np.zeros_like(thrust_coefficient)
        return np.clip(self._hover / thrust_coefficient / np.cos(tilt_rad)[:, None], 0.0, 1.0)

    def reset(self, ids: np.ndarray, spec: EpisodeSpec) -> None:
        """Start episodes ``spec`` (one row each) in simulations ``ids``."""
        ix = self.index
        ids = np.asarray(ids, dtype=np.int32)
        # No Batch.reset: every state field the model uses (qpos, qvel, act, ctrl,
        # xfrc_applied) is written below and forward() recomputes the rest; reset cost ~4 ms a
        # call, about a tenth of a 1024-env step.
        for f in fields(spec):
            value = getattr(spec, f.name)
            if isinstance(value, DomainSample):
                for g in fields(value):
                    getattr(self.spec.domain, g.name)[ids] = getattr(value, g.name)
            else:
                getattr(self.spec, f.name)[ids] = value
        d = spec.domain
        rate = d.tilt_rate_limit
        self._gain[ids[:, None], self._motors, 0] = d.thrust_coefficient
        self._gear[ids[:, None], self._motors, 5] = self._yaw_sign * d.moment_coefficient
        self._dynprm[ids[:, None], self._motors, 0] = d.motor_time_constant[:, None]
        self._gain[ids, ix.tilt_actuator, 0] = self._servo_stiffness * rate
        tilt = self.vehicle.tilt
        self._actrange[ids, ix.tilt_actuator] = np.column_stack(
            [tilt.min_angle / rate, tilt.max_angle / rate])
        root = ix.root_qpos.start
        self._qpos[ids, root:root + 3] = spec.position_enu
        self._qpos[ids, root + 3:root + 7] = spec.quat_enu_flu
        vel = ix.root_qvel.start
        self._qvel[ids, vel:vel + 3] = spec.velocity_enu
        self._qvel[ids, vel + 3:vel + 6] = spec.rates_flu
        for adr in ix.tilt_qpos:
            self._qpos[ids, adr] = spec.tilt_rad
        for adr in ix.tilt_dof:
            self._qvel[ids, adr] = 0.0
        self._act[ids[:, None], np.asarray(ix.motor_act)] = spec.motor_state
        self._act[ids, ix.tilt_act] = spec.tilt_rad / rate
        self._ctrl[ids] = 0.0
        self._xfrc[ids] = 0.0
        self.disturbance.reset(ids, Pulses(spec.push_force_flu, spec.push_moment_flu,
                                           spec.push_start_s, spec.push_duration_s))
        self.batch.forward(ids)
        self.steps[ids] = 0
        self.history.reset(ids)
        self.first_contact[ids] = False
        self.touchdown_tilt[ids] = 0.0
        self.touchdown_speed[ids] = 0.0
        self.touchdown_distance[ids] = 0.0
        self.previous_descent[ids] = -spec.velocity_enu[:, 2]
        self.contact_force[ids] = 0.0
        self.impulse[ids] = 0.0
        state = self._true_state(ids)
        self.frames[:, ids] = self._noisy(state)
        self._write_obs(ids, state)

    def observations(self) -> tuple[np.ndarray, np.ndarray]:
        """Current (policy, critic) observations."""
        return self._policy_obs, self._critic_obs

    # ----------------------------------------------------------------------------- step

    def step(self, raw_action: np.ndarray, auto_reset: bool = True) -> Step:
        """Apply raw actions (N, 5) for one control period."""
        ix, n = self.index, self.num_envs
        action = contract.clip_action(raw_action)
        previous = self.history.last.copy()
        motors, tilt_rate = contract.map_action(action, self.config.tilt_rate_min)
        self._ctrl[:, self._motors] = motors
        self._ctrl[:, ix.tilt_actuator] = tilt_rate
        self._apply_push()
        self.batch.step(None, self.substeps)
        self.steps += 1
        self.history.push(action)

        qpos, qvel, sensors = self._qpos, self._qvel, self._sensordata
        root, vel = ix.root_qpos.start, ix.root_qvel.start
        position = qpos[:, root:root + 3]
        rotation = quat_to_matrix(qpos[:, root + 3:root + 7])
        velocity = qvel[:, vel:vel + 3]
        rates = qvel[:, vel + 3:vel + 6]
        tilt = qpos[:, ix.tilt_qpos[0]]
        blocks = np.asarray((*ix.wheel_contact, ix.base_contact))
        found = sensors[:, blocks] > 0
        force = np.stack([sensors[:, b + 1:b + 4] for b in blocks], axis=1)
        wheel = np.any(found[:, :NUM_ROTORS], axis=1)
        base = found[:, NUM_ROTORS]
        force_change = np.sum(np.linalg.norm(force - self.contact_force, axis=2), axis=1)
        self.contact_force = force
        self.impulse = force_change * self.dt
        distance = np.linalg.norm(self.spec.goal_enu[:, :2] - position[:, :2], axis=1)

        touchdown_now = wheel & ~self.first_contact
        self.touchdown_tilt = np.where(touchdown_now, tilt, self.touchdown_tilt)
        self.touchdown_speed = np.where(touchdown_now, self.previous_descent, self.touchdown_speed)
        self.touchdown_distance = np.where(touchdown_now, distance, self.touchdown_distance)
        belly = base & ~wheel & ~self.first_contact
        self.first_contact |= wheel
        self.previous_descent = -velocity[:, 2]

        cfg = self.config
        finite = np.all(np.isfinite(qpos), axis=1) & np.all(np.isfinite(qvel), axis=1)
        terminated = (
            ~finite
            | (np.linalg.norm(velocity, axis=1) > cfg.max_speed)
            | (distance > cfg.max_distance_xy)
            | (position[:, 2] > cfg.max_height)
            | (np.linalg.norm(rates, axis=1) > cfg.max_body_rate)
        )
        if cfg.terminate_on_belly_landing:
            terminated |= belly
        truncated = (self.steps >= self.max_steps) & ~terminated

        inputs = RewardInputs(
            dt=self.dt, velocity_enu=velocity, rates_flu=rates, action=action,
            previous_action=previous, motors=motors, rotation_zz=rotation[:, 2, 2],
            height=position[:, 2], distance_xy=distance, tilt_rad=tilt, wheel_contact=wheel,
            first_contact=self.first_contact.copy(), touchdown_now=touchdown_now,
            touchdown_tilt_rad=self.touchdown_tilt.copy(),
            touchdown_speed=self.touchdown_speed.copy(),
            touchdown_distance=self.touchdown_distance.copy(),
            contact_force_change=force_change, died=terminated, timed_out=truncated,
        )
        reward, terms = compute_rewards(inputs, self.reward_config)
        reward = np.where(finite, reward, self.reward_config.died)

        result = Step(
            policy_obs=self._policy_obs, critic_obs=self._critic_obs, reward=reward,
            terminated=terminated, truncated=truncated, terms=terms, wheel_contact=wheel,
            base_contact=base, tilt_rad=tilt.copy(), vertical_velocity=velocity[:, 2].copy(),
            distance_xy=distance, height_m=position[:, 2].copy(), time_s=self.steps * self.dt,
            first_contact=inputs.first_contact, touchdown_tilt_rad=inputs.touchdown_tilt_rad,
            touchdown_speed=inputs.touchdown_speed, touchdown_distance=inputs.touchdown_distance,
        )
        all_ids = np.arange(n)
        state = self._true_state(all_ids)
        self.frames = np.roll(self.frames, 1, axis=0)
        self.frames[0] = self._noisy(state)
        self._write_obs(all_ids, state)
        done = np.flatnonzero(terminated | truncated)
        if auto_reset and done.size:
            self.reset(done, self.sample_episodes(done.size))
        return result

    # ----------------------------------------------------------------------------- helpers

    def _apply_push(self) -> None:
        """The disturbance of this control step on the base (body FLU -> world ENU)."""
        ix = self.index
        force_flu, moment_flu = self.disturbance.wrench_flu(self.rng, self.steps * self.dt)
        root = ix.root_qpos.start
        rotation = quat_to_matrix(self._qpos[:, root + 3:root + 7])
        self._xfrc[:, ix.base_body, :3] = np.einsum("nij,nj->ni", rotation, force_flu)
        self._xfrc[:, ix.base_body, 3:] = np.einsum("nij,nj->ni", rotation, moment_flu)

    def _true_state(self, ids: np.ndarray) -> np.ndarray:
        ix = self.index
        root, vel = ix.root_qpos.start, ix.root_qvel.start
        qpos, qvel = self._qpos[ids], self._qvel[ids]
        return contract.build_state(
            self.spec.goal_enu[ids] - qpos[:, root:root + 3],
            quat_to_matrix(qpos[:, root + 3:root + 7]),
            qvel[:, vel:vel + 3], qvel[:, vel + 3:vel + 6], qpos[:, ix.tilt_qpos[0]])

    def _noisy(self, state: np.ndarray) -> np.ndarray:
        if not self.config.observation_noise:
            return state
        return state + self.rng.uniform(-1.0, 1.0, state.shape) * self._noise

    def _write_obs(self, ids: np.ndarray, state: np.ndarray) -> None:
        delay = self.spec.domain.delay_steps[ids]
        delayed = self.frames[delay, ids]
        history = self.history.values[ids]
        self._policy_obs[ids] = contract.join_observation(delayed, history)
        self._critic_obs[ids] = np.concatenate(
            [contract.join_observation(state, history), self._privileged(ids)], axis=1)

    def _privileged(self, ids: np.ndarray) -> np.ndarray:
        d, cfg = self.spec.domain, self.config
        time_s = self.steps[ids] * self.dt
        return np.column_stack([
            self.disturbance.privileged(ids, time_s),
            time_s / cfg.episode_length_s,
            self.impulse[ids],
            self._act[ids][:, np.asarray(self.index.motor_act)],
            d.thrust_coefficient[ids].mean(axis=1) / self.thrust_scale,
            d.moment_coefficient[ids].mean(axis=1) / self.moment_scale,
            d.motor_time_constant[ids] / self.vehicle.rotors.time_constant,
            d.tilt_rate_limit[ids] / self.vehicle.tilt.rate_limit,
            d.delay_steps[ids],
            self.first_contact[ids],
            self.touchdown_tilt[ids],
        ])
