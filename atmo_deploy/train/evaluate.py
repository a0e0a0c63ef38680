"""Batched, deterministic evaluation of a policy: every episode in one ``mujoco.batch``.

Used by ``atmo-train eval``, by training (the time-to-quality curve) and by the benchmark.
Success, touchdown tilt and touchdown speed come from :mod:`atmo_deploy.landing`.

The paper's push grid (8 x 8 pushes at t = 0.5 s for 0.1 s, magnitudes 0.6-8.0 c_T, directions
in the first quadrant of the body xy plane, T_m = 0.15 s, 20 ms delay, level start at 2 m) is::

    import numpy as np
    from atmo_deploy.train.evaluate import EvalSpec, evaluate
    c_t = float(np.mean(vehicle.rotors.thrust_coefficient))
    mag, ang = np.meshgrid(np.linspace(0.6, 8.0, 8) * c_t, np.linspace(0, np.pi / 2, 8))
    force = np.stack([mag * np.cos(ang), mag * np.sin(ang), 0 * mag], -1).reshape(-1, 3)
    n = len(force)
    spec = EvalSpec(episodes=n, randomize=False, noise=False, seed=0,
                    motor_time_constant=0.15, delay_steps=1,
                    efficiency=None,             # or (0.8, 0.9, 0.85, 1.1)
                    push_force_flu=force, push_start_s=np.full(n, 0.5),
                    push_duration_s=np.full(n, 0.1),
                    position_enu=np.tile([0.0, 0.0, 2.0], (n, 1)),
                    quat_enu_flu=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
                    tilt_rad=np.zeros(n))
    result = evaluate("policies/atmo", vehicle, spec)
    result.outcome.success, result.outcome.touchdown_speed   # (64,) each

Any field left None is drawn from the training distribution (with ``randomize`` and ``push``
deciding whether parameters and pushes are random); velocities and rates default to zero
when a start pose is given. Random pushes follow ``EvalSpec.disturbance`` (``paper`` by
default, whatever the policy was trained with, so that every policy meets the same bar);
explicit pushes are the given-pulses case of that model (:mod:`atmo_deploy.disturbance`),
applied by the same code as in training.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from atmo_deploy.landing import LandingOutcome, TouchdownTracker
from atmo_deploy.train.config import EnvConfig, RewardConfig
from atmo_deploy.train.domain import DomainRanges, default_ranges
from atmo_deploy.train.env import AtmoEnv, EpisodeSpec, Step, disturbance_model
from atmo_deploy.vehicle import NUM_ROTORS, Vehicle

PolicyFn = Callable[[np.ndarray], np.ndarray]
EXPLICIT_PUSH_FIELDS = ("push_force_flu", "push_moment_flu", "push_start_s", "push_duration_s")


@dataclass
class EvalSpec:
    """What to evaluate (arrays have a leading axis of ``episodes``; None = draw from the task).

    Attributes:
        episodes: number of episodes (all run in one batch).
        push: random pushes from ``disturbance`` when no explicit push is given.
        disturbance: the disturbance model of random pushes (:mod:`atmo_deploy.disturbance`).
        randomize: random c_T, c_M, T_m, tilt rate and latency (else nominal values).
        noise: observation noise.
        seed: seed of everything random.
        motor_time_constant: fixed T_m (s) for every episode.
        delay_steps: fixed observation delay (control steps) for every episode.
        efficiency: per-rotor thrust (and moment) scale, (4,), PX4 order, on top of c_T.
        push_force_flu: (n, 3) push force (N, body frame).
        push_moment_flu: (n, 3) push moment (N m, body frame); zero when a force is given alone.
        push_start_s, push_duration_s: (n,) push timing (s).
        position_enu: (n, 3) start position (m); quat_enu_flu (n, 4); velocity_enu (n, 3);
        rates_flu: (n, 3); tilt_rad: (n,) start state.
    """

    episodes: int = 1000
    push: bool = True
    disturbance: str = "paper"
    randomize: bool = True
    noise: bool = True
    seed: int = 0
    motor_time_constant: float | None = None
    delay_steps: int | None = None
    efficiency: tuple[float, ...] | None = None
    push_force_flu: np.ndarray | None = None
    push_moment_flu: np.ndarray | None = None
    push_start_s: np.ndarray | None = None
    push_duration_s: np.ndarray | None = None
    position_enu: np.ndarray | None = None
    quat_enu_flu: np.ndarray | None = None
    velocity_enu: np.ndarray | None = None
    rates_flu: np.ndarray | None = None
    tilt_rad: np.ndarray | None = None


@dataclass
class EvalResult:
    """Outcome of an evaluation.

    Attributes:
        outcome: per-episode landing outcome (:class:`atmo_deploy.landing.LandingOutcome`).
        terminated: (n,) the episode ended early.
        summary: the aggregate figures of ``atmo-train eval --json``.
        episodes: what was flown (start states, pushes and each episode's parameters).
    """

    outcome: LandingOutcome
    terminated: np.ndarray
    summary: dict[str, Any]
    episodes: EpisodeSpec


def as_policy_fn(policy: Any) -> PolicyFn:
    """A numpy function obs (N, 69) float32 -> raw action (N, 5) from a torch module, a
    loaded bundle (:class:`atmo_deploy.policy.PolicyBundle`), a path to one, or a function."""
    if isinstance(policy, torch.nn.Module):
        module = policy

        def run(obs: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return module(torch.from_numpy(np.ascontiguousarray(obs))).numpy()
        return run
    if isinstance(policy, str) or hasattr(policy, "__fspath__"):
        from atmo_deploy.policy import load_policy
        return load_policy(policy)
    if callable(policy):
        return policy
    raise TypeError(f"cannot evaluate a {type(policy).__name__}")


def summarize(outcome: LandingOutcome) -> dict[str, Any]:
    """Aggregate figures (means over touched-down episodes where a touchdown is needed)."""
    touched = outcome.touched_down

    def mean(values: np.ndarray) -> float | None:
        return float(np.mean(values[touched])) if touched.any() else None

    tilt = mean(np.degrees(outcome.touchdown_tilt_rad))
    return {
        "episodes": int(outcome.success.size),
        "success_rate": float(np.mean(outcome.success)),
        "touchdown_rate": float(np.mean(touched)),
        "belly_landing_rate": float(np.mean(outcome.belly_landing)),
        "terminated_rate": float(np.mean(outcome.terminated)),
        "touchdown_tilt_deg_mean": tilt,
        "touchdown_tilt_deg_p10": (float(np.percentile(np.degrees(
            outcome.touchdown_tilt_rad[touched]), 10)) if touched.any() else None),
        "touchdown_speed_mean": mean(outcome.touchdown_speed),
        "touchdown_speed_p90": (float(np.percentile(outcome.touchdown_speed[touched], 90))
                                if touched.any() else None),
        "touchdown_distance_mean": mean(outcome.touchdown_distance),
        "final_distance_mean": float(np.nanmean(outcome.final_distance)),
    }


def _episodes(env: AtmoEnv, spec: EvalSpec, vehicle: Vehicle) -> EpisodeSpec:
    n = spec.episodes
    episodes = env.sample_episodes(n)
    d = episodes.domain
    if spec.motor_time_constant is not None:
        d.motor_time_constant[:] = spec.motor_time_constant
    if spec.delay_steps is not None:
        d.delay_steps[:] = spec.delay_steps
    if spec.efficiency is not None:
        scale = np.asarray(spec.efficiency, dtype=float) / np.asarray(vehicle.rotors.efficiency)
        d.thrust_coefficient *= scale.reshape(1, NUM_ROTORS)
    if spec.push_force_flu is not None:
        episodes.push_force_flu[:] = spec.push_force_flu
        episodes.push_moment_flu[:] = 0.0 if spec.push_moment_flu is None else spec.push_moment_flu
    elif spec.push_moment_flu is not None:
        episodes.push_moment_flu[:] = spec.push_moment_flu
    for name in ("push_start_s", "push_duration_s", "position_enu", "quat_enu_flu",
                 "velocity_enu", "rates_flu", "tilt_rad"):
        value = getattr(spec, name)
        if value is not None:
            getattr(episodes, name)[:] = value
    if spec.position_enu is not None:
        for name in ("velocity_enu", "rates_flu"):
            if getattr(spec, name) is None:
                getattr(episodes, name)[:] = 0.0
    episodes.motor_state[:] = env.initial_motor_state(d.thrust_coefficient, episodes.tilt_rad)
    return episodes


def mean_step_reward(policy: Any, vehicle: Vehicle, env_config: EnvConfig,
                     reward_config: RewardConfig, ranges: DomainRanges, steps: int,
                     seed: int = 0) -> float:
    """Mean reward per environment step of the deterministic ``policy`` on the training task
    (episodes reset as in training), over ``steps`` control steps of ``env_config.num_envs``."""
    run = as_policy_fn(policy)
    env = AtmoEnv(vehicle, env_config, reward_config, ranges, seed=seed)
    obs, _ = env.observations()
    total = 0.0
    for _ in range(steps):
        step = env.step(run(obs))
        total += float(step.reward.mean())
        obs = step.policy_obs
    return total / steps


def evaluate(policy: Any, vehicle: Vehicle, spec: EvalSpec, env_config: EnvConfig | None = None,
             ranges: DomainRanges | None = None,
             on_step: Callable[[Step], None] | None = None) -> EvalResult:
    """Run ``spec.episodes`` deterministic episodes of ``policy`` on ``vehicle``.

    Args:
        policy: torch module, bundle, bundle path or numpy function (see :func:`as_policy_fn`).
        vehicle: the vehicle to fly.
        spec: what to evaluate.
        env_config: task settings (default: :class:`EnvConfig`; ``num_envs``, ``randomize``,
            ``push`` and ``observation_noise`` are taken from ``spec``, ``tilt_rate_min`` from
            a bundle's metadata).
        ranges: randomisation ranges (default: the paper's around ``vehicle``).
        on_step: called with every control step's :class:`~atmo_deploy.train.env.Step` (all
            episodes; the ones that ended keep being stepped), e.g. to record trajectories.
    """
    run = as_policy_fn(policy)
    base = env_config or EnvConfig()
    config = dataclasses.replace(base, num_envs=spec.episodes, randomize=spec.randomize,
                                 push=spec.push, disturbance=spec.disturbance,
                                 observation_noise=spec.noise)
    if hasattr(run, "tilt_rate_min"):  # a bundle knows its action mapping
        config = dataclasses.replace(config, tilt_rate_min=run.tilt_rate_min)
    explicit = any(getattr(spec, name) is not None for name in EXPLICIT_PUSH_FIELDS)
    env = AtmoEnv(vehicle, config, RewardConfig(), ranges or default_ranges(vehicle),
                  seed=spec.seed,
                  disturbance=disturbance_model(config).given() if explicit else None)
    episodes = _episodes(env, spec, vehicle)
    env.reset(np.arange(spec.episodes), episodes)
    tracker = TouchdownTracker(spec.episodes)
    ended = np.zeros(spec.episodes, dtype=bool)
    obs, _ = env.observations()
    for _ in range(env.max_steps):
        step = env.step(run(obs), auto_reset=False)
        tracker.update(step.time_s, step.wheel_contact, step.base_contact, step.tilt_rad,
                       step.vertical_velocity, step.distance_xy, step.terminated & ~ended)
        ended |= step.terminated
        if on_step is not None:
            on_step(step)
        obs = step.policy_obs
    outcome = tracker.outcome()
    return EvalResult(outcome=outcome, terminated=outcome.terminated, summary=summarize(outcome),
                      episodes=episodes)


def edge_evaluations(policy: Any, vehicle: Vehicle, spec: EvalSpec, ranges: DomainRanges
                     ) -> dict[str, dict[str, Any]]:
    """``spec`` evaluated with T_m fixed at the low and high ends of its range, and with the
    latency fixed at the shortest and longest delay of its range (whole control steps); other
    parameters stay as ``spec`` says. Keys like ``"T_m=0.10s"``, ``"delay=2steps"``."""
    period = vehicle.simulation.control_period
    cases = {}
    for value in (ranges.motor_time_constant.low, ranges.motor_time_constant.high):
        cases[f"T_m={value:.2f}s"] = dataclasses.replace(spec, motor_time_constant=value)
    for value in (ranges.observation_delay.low, ranges.observation_delay.high):
        steps = int(np.rint(value / period))
        cases[f"delay={steps}steps"] = dataclasses.replace(spec, delay_steps=steps)
    return {name: evaluate(policy, vehicle, case, ranges=ranges).summary
            for name, case in cases.items()}
