"""Training throughput against raw ``mujoco.batch`` stepping of the same model, same run.

Environment figures (N = 1024, same model and thread count, flying start states): raw
``Batch.step(nstep=4)`` (ctrl written, nothing read), the full environment step (actions,
pushes, contacts, rewards, terminations, delayed noisy observations, auto-reset), and
collection (environment plus actor inference). The env/raw ratio is the task logic's overhead.

Training figures (the default configuration: 512 environments, horizon 32, rsl_rl PPO, the
update on a second thread while the next rollout is collected, one torch and one MuJoCo
thread): a short training run of :func:`atmo_deploy.train.runner.iteration_loop` (the
training loop's body), its end-to-end env-steps/s next to the raw-stepping baseline at the same
N measured in the same run (:func:`atmo_deploy.train.throughput.raw_step_rate`), and the PPO
update's share of the wall time, which counts only the update's time not hidden behind the
collection; the same for the sequential loop (collect, then update, two threads each; the
default until session 8). Ratios and shares do not depend on the machine's speed; the issue's
target for the update share is <= 20 %.

``ATMO_BENCH_TRAIN_LEVERS=1`` also times the update-share levers of :data:`LEVERS` (config
overrides of the sequential loop, and two of the default).
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from atmo_deploy.train.config import (
    EnvConfig,
    PPOConfig,
    RewardConfig,
    TrainConfig,
    config_from_dict,
)
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import AtmoEnv
from atmo_deploy.train.ppo import RslVecEnv, build_ppo
from atmo_deploy.train.runner import iteration_loop
from atmo_deploy.train.throughput import raw_step_rate
from atmo_deploy.vehicle import Vehicle, load_vehicle, static_hover_trim

NUM_ENVS = 1024
STEPS = 40
REPEATS = 3
WARMUP_ITERATIONS = 2
ITERATIONS = 6
SEQUENTIAL = {  # collect, then update: the default until session 8
    "ppo": {"overlap_update": False, "num_epochs": 4}, "env": {"nthread": 2},
    "run": {"torch_threads": 2}}


def _sequential(overrides: dict) -> dict:
    """``overrides`` on top of :data:`SEQUENTIAL` (section by section)."""
    return {name: {**SEQUENTIAL.get(name, {}), **overrides.get(name, {})}
            for name in SEQUENTIAL.keys() | overrides.keys()}


LEVERS = {  # name -> TrainConfig overrides (sections as in a --config file)
    "2 epochs x 2 minibatches": _sequential({"ppo": {"num_epochs": 2}}),
    "4 epochs x 1 minibatch": _sequential({"ppo": {"num_minibatches": 1}}),
    "2 epochs x 1 minibatch": _sequential({"ppo": {"num_epochs": 2, "num_minibatches": 1}}),
    "1024 envs, 4 x 4 (same minibatch size)": _sequential({"env": {"num_envs": 1024},
                                                           "ppo": {"num_minibatches": 4}}),
    "1024 envs, 2 x 2 (double minibatch)": _sequential({"env": {"num_envs": 1024},
                                                        "ppo": {"num_epochs": 2}}),
    "actor and critic 2 x 64": _sequential({"ppo": {"actor_hidden": [64, 64],
                                                    "critic_hidden": [64, 64]}}),
    "256 envs (twice the updates per env-step)": _sequential({"env": {"num_envs": 256}}),
    "256 envs, actor and critic 2 x 64": _sequential({"env": {"num_envs": 256}, "ppo": {
        "actor_hidden": [64, 64], "critic_hidden": [64, 64]}}),
    "1 torch thread": _sequential({"run": {"torch_threads": 1}}),
    "overlapped update, 256 envs": {"env": {"num_envs": 256}},
    "overlapped update, 4 epochs": {"ppo": {"num_epochs": 4}},
}


def training_rows(vehicle: Vehicle, config: TrainConfig, label: str) -> list[dict]:
    """A short training run of ``config``: env-steps/s and update share, with the raw-stepping
    baseline at the same N measured just before."""
    torch.set_num_threads(config.run.torch_threads)
    torch.manual_seed(0)
    n, horizon = config.env.num_envs, config.ppo.horizon
    baseline = raw_step_rate(vehicle, n, config.env.nthread)
    env = AtmoEnv(vehicle, config.env, config.reward, default_ranges(vehicle), seed=0)
    venv = RslVecEnv(env)
    alg = build_ppo(venv, config.ppo)
    alg.train_mode()
    obs = venv.get_observations()
    loop = iteration_loop(alg, venv, config.ppo)
    collect = update = wait = 0.0
    for i in range(WARMUP_ITERATIONS + ITERATIONS):
        it = loop(obs, horizon)
        obs = it.obs
        if i >= WARMUP_ITERATIONS:
            collect += it.collect_s
            update += it.update_s
            wait += it.wait_s
    loop.close()
    rate = ITERATIONS * n * horizon / (collect + wait)
    ppo = config.ppo
    note = (f"{label}: N={n} x horizon {horizon}, {ppo.num_epochs} epochs x "
            f"{ppo.num_minibatches} minibatches, {ITERATIONS} iterations, "
            f"{config.run.torch_threads} torch / {config.env.nthread} MuJoCo threads")
    return [
        {"area": "train", "metric": f"raw mujoco.batch env-steps/s (N={n}, baseline)",
         "value": baseline, "unit": "env-steps/s"},
        {"area": "train", "metric": f"training env-steps/s ({label})", "value": rate,
         "unit": "env-steps/s", "note": note},
        {"area": "train", "metric": f"training / raw batch ({label})", "value": rate / baseline,
         "unit": "ratio"},
        {"area": "train", "metric": f"PPO update share of wall time ({label})",
         "value": wait / (collect + wait), "unit": "fraction", "target": "<= 0.20",
         "note": f"update {update / ITERATIONS:.3f} s ({wait / ITERATIONS:.3f} s of it not "
                 f"hidden behind collection), collection {collect / ITERATIONS:.3f} s per "
                 "iteration"},
    ]


def _best_rate(fn, steps: int) -> float:
    rates = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn(steps)
        rates.append(NUM_ENVS * steps / (time.perf_counter() - start))
    return float(np.median(rates))


def run() -> list[dict]:
    """Env-steps/s of raw batch stepping, the environment and collection; a short training
    run's env-steps/s and update share against raw stepping at its N."""
    torch.set_num_threads(2)
    vehicle = load_vehicle(None)
    env = AtmoEnv(vehicle, EnvConfig(num_envs=NUM_ENVS, nthread=2), RewardConfig(),
                  default_ranges(vehicle), seed=0)
    trim = static_hover_trim(env.model, 0.0)
    action = np.zeros((NUM_ENVS, 5))
    action[:, :4] = 2.0 * trim - 1.0
    ctrl = env.batch.bind("ctrl")

    def raw(steps: int) -> None:
        for _ in range(steps):
            ctrl[:, :4] = trim
            env.batch.step(None, env.substeps)

    def environment(steps: int) -> None:
        for _ in range(steps):
            env.step(action)

    venv = RslVecEnv(env)
    alg = build_ppo(venv, PPOConfig())

    def collection(steps: int) -> None:
        obs = venv.get_observations()
        with torch.inference_mode():
            for _ in range(steps):
                obs, *_ = venv.step(alg.actor(obs, stochastic_output=True))

    def reset_all() -> None:
        env.reset(np.arange(NUM_ENVS), env.sample_episodes(NUM_ENVS))

    reset_all()
    raw_rate = _best_rate(raw, STEPS)
    reset_all()
    env_rate = _best_rate(environment, STEPS)
    reset_all()
    collect_rate = _best_rate(collection, STEPS)
    note = f"N={NUM_ENVS}, {env.config.nthread} MuJoCo threads, 4 substeps per env step"
    training = training_rows(vehicle, TrainConfig(), "default config")
    training += training_rows(vehicle, config_from_dict(SEQUENTIAL), "sequential loop")
    if os.environ.get("ATMO_BENCH_TRAIN_LEVERS"):
        for name, overrides in LEVERS.items():
            training += training_rows(vehicle, config_from_dict(overrides), name)[1:]
    return [
        {"area": "train", "metric": "raw mujoco.batch env-steps/s", "value": raw_rate,
         "unit": "env-steps/s", "note": note},
        {"area": "train", "metric": "environment env-steps/s", "value": env_rate,
         "unit": "env-steps/s", "note": note},
        {"area": "train", "metric": "environment / raw batch", "value": env_rate / raw_rate,
         "unit": "ratio", "target": ">= 0.7"},
        {"area": "train", "metric": "collection (env + actor) env-steps/s",
         "value": collect_rate, "unit": "env-steps/s", "note": note},
        *training,
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
