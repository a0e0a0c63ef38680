"""GAE and time-out bootstrapping of the PPO glue, on a three-step example worked by hand."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from atmo_deploy import contract
from atmo_deploy.train.config import PPOConfig
from atmo_deploy.train.env import CRITIC_OBS_SIZE
from atmo_deploy.train.ppo import build_ppo


class OneEnv:
    """The smallest thing build_ppo needs: one environment's observations."""

    num_envs = 1
    device = "cpu"

    def get_observations(self):
        return TensorDict({"policy": torch.zeros(1, contract.OBS_SIZE),
                           "critic": torch.zeros(1, CRITIC_OBS_SIZE)}, batch_size=[1])


def ppo_with_constant_critic(value: float, horizon: int = 3):
    cfg = PPOConfig(horizon=horizon, gamma=0.9, lam=0.8, obs_normalization=False)
    alg = build_ppo(OneEnv(), cfg)
    last = alg.critic.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)
    return alg


def run_three_steps(alg, rewards, dones, time_outs=(0, 0, 0)):
    obs = OneEnv().get_observations()
    for r, d, t in zip(rewards, dones, time_outs, strict=True):
        alg.act(obs)
        alg.process_env_step(obs, torch.tensor([float(r)]), torch.tensor([float(d)]),
                             {"time_outs": torch.tensor([float(t)])})


def test_gae_three_steps_by_hand():
    # gamma 0.9, lambda 0.8; V = 0.5, 1.0, 1.5 for the stored steps, V(last obs) = 2.0.
    alg = ppo_with_constant_critic(2.0)
    run_three_steps(alg, [1.0, 2.0, 3.0], [0, 0, 0])
    alg.storage.values[:, 0, 0] = torch.tensor([0.5, 1.0, 1.5])
    alg.compute_returns(OneEnv().get_observations())
    # delta2 = 3 + .9*2 - 1.5 = 3.3;  A2 = 3.3
    # delta1 = 2 + .9*1.5 - 1 = 2.35; A1 = 2.35 + .72*3.3 = 4.726
    # delta0 = 1 + .9*1 - .5 = 1.4;   A0 = 1.4 + .72*4.726 = 4.80272
    np.testing.assert_allclose(alg.storage.returns[:, 0, 0].numpy(),
                               [4.80272 + 0.5, 4.726 + 1.0, 3.3 + 1.5], rtol=1e-6)


def test_gae_stops_at_a_terminal_step():
    alg = ppo_with_constant_critic(2.0)
    run_three_steps(alg, [1.0, 2.0, 3.0], [0, 1, 0])
    alg.storage.values[:, 0, 0] = torch.tensor([0.5, 1.0, 1.5])
    alg.compute_returns(OneEnv().get_observations())
    # Step 1 ends its episode: delta1 = 2 - 1 = 1, A1 = 1; A0 = 1.4 + .72*1 = 2.12.
    np.testing.assert_allclose(alg.storage.returns[:, 0, 0].numpy(),
                               [2.12 + 0.5, 1.0 + 1.0, 3.3 + 1.5], rtol=1e-6)


def test_time_out_bootstraps_with_the_value_of_the_step():
    alg = ppo_with_constant_critic(2.0)
    run_three_steps(alg, [1.0, 2.0, 3.0], [0, 1, 0], time_outs=[0, 1, 0])
    # A time-limit end adds gamma * V(s_t) = 0.9 * 2.0 to that step's reward.
    assert alg.storage.rewards[1, 0, 0].item() == pytest.approx(2.0 + 1.8)
    assert alg.storage.rewards[0, 0, 0].item() == pytest.approx(1.0)
