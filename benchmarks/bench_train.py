"""Training environment throughput against raw ``mujoco.batch`` stepping of the same model.

Three figures from one run, same model, same N and thread count, hovering start states:
raw ``Batch.step(nstep=4)`` (ctrl written, nothing read), the full environment step (actions,
pushes, contacts, rewards, terminations, delayed noisy observations, auto-reset), and
collection (environment plus actor inference). The env/raw ratio is the task logic's overhead.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from atmo_deploy.train.config import EnvConfig, PPOConfig, RewardConfig
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import AtmoEnv
from atmo_deploy.train.ppo import RslVecEnv, build_ppo
from atmo_deploy.vehicle import load_vehicle, static_hover_trim

NUM_ENVS = 1024
STEPS = 40
REPEATS = 3


def _best_rate(fn, steps: int) -> float:
    rates = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn(steps)
        rates.append(NUM_ENVS * steps / (time.perf_counter() - start))
    return float(np.median(rates))


def run() -> list[dict]:
    """Env-steps/s of raw batch stepping, the environment and collection."""
    torch.set_num_threads(2)
    vehicle = load_vehicle(None)
    env = AtmoEnv(vehicle, EnvConfig(num_envs=NUM_ENVS), RewardConfig(), default_ranges(vehicle),
                  seed=0)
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
    return [
        {"area": "train", "metric": "raw mujoco.batch env-steps/s", "value": raw_rate,
         "unit": "env-steps/s", "note": note},
        {"area": "train", "metric": "environment env-steps/s", "value": env_rate,
         "unit": "env-steps/s", "note": note},
        {"area": "train", "metric": "environment / raw batch", "value": env_rate / raw_rate,
         "unit": "ratio", "target": ">= 0.7"},
        {"area": "train", "metric": "collection (env + actor) env-steps/s",
         "value": collect_rate, "unit": "env-steps/s", "note": note},
    ]


if __name__ == "__main__":
    for row in run():
        print(row)
