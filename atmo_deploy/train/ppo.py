"""Glue between :class:`~atmo_deploy.train.env.AtmoEnv` and rsl_rl's PPO (rsl-rl-lib).

rsl_rl supplies the algorithm (clipped PPO, GAE, adaptive-KL learning rate, time-out
bootstrapping), the models (``MLPModel`` with a state-independent Gaussian and running
observation normalisation) and the rollout storage. This module only adapts the numpy
environment to rsl_rl's ``VecEnv`` contract (a ``TensorDict`` with the ``policy`` and the
asymmetric ``critic`` observation) and builds the algorithm from :class:`PPOConfig`.
"""

from __future__ import annotations

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.models import MLPModel
from rsl_rl.modules import GaussianDistribution
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from atmo_deploy import contract
from atmo_deploy.train.config import PPOConfig
from atmo_deploy.train.env import AtmoEnv, Step
from atmo_deploy.train.rewards import TERMS

OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}


class RslVecEnv(VecEnv):
    """:class:`AtmoEnv` seen through rsl_rl's ``VecEnv`` interface (torch tensors on ``device``).

    ``step`` returns (observations, rewards (N,), dones (N,), extras) where
    ``extras["time_outs"]`` marks time-limit ends (bootstrapped by PPO) and ``extras["log"]``
    holds the mean of every reward term as ``/reward/<name>``. The last :class:`Step` is kept
    in :attr:`last_step` for episode statistics.
    """

    def __init__(self, env: AtmoEnv, device: str = "cpu") -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = contract.ACTION_SIZE
        self.max_episode_length = env.max_steps
        self.episode_length_buf = torch.zeros(env.num_envs, dtype=torch.long)
        self.device = device
        self.cfg = env.config
        self.last_step: Step | None = None

    def get_observations(self) -> TensorDict:
        """The current policy and critic observations."""
        policy, critic = self.env.observations()
        return TensorDict({"policy": torch.from_numpy(policy.copy()),
                           "critic": torch.from_numpy(critic.copy())},
                          batch_size=[self.num_envs]).to(self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Advance every environment one control step with raw actions (N, 5)."""
        step = self.env.step(actions.cpu().numpy().astype(np.float64))
        self.last_step = step
        dones = step.terminated | step.truncated
        self.episode_length_buf = torch.from_numpy(self.env.steps.copy())
        extras = {
            "time_outs": torch.from_numpy(step.truncated.astype(np.float32)).to(self.device),
            # Every term, zero-scale ones as 0, so metrics.csv keeps its columns across configs.
            "log": {f"/reward/{name}": float(step.terms[name].mean()) if name in step.terms
                    else 0.0 for name in TERMS},
        }
        return (self.get_observations(),
                torch.from_numpy(step.reward.astype(np.float32)).to(self.device),
                torch.from_numpy(dones.astype(np.float32)).to(self.device), extras)


class SeededGaussian(GaussianDistribution):
    """rsl_rl's state-independent Gaussian, sampling from its own ``torch.Generator``.

    The overlapped loop's collector acts with it while the update thread draws from torch's
    global generator (minibatch permutations, the update's own samples). With one shared
    generator the two threads' draws interleave as the scheduler runs them, and a seeded run
    is not repeatable; with this one each thread has its own stream.
    """

    def __init__(self, output_dim: int, seed: int, device: str = "cpu", **kwargs) -> None:
        super().__init__(output_dim, **kwargs)
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)

    def sample(self) -> torch.Tensor:
        """A draw of the raw action (the distribution's units) from :attr:`generator`."""
        normal = self._distribution
        noise = torch.randn(normal.loc.shape, generator=self.generator,
                            dtype=normal.loc.dtype, device=normal.loc.device)
        return normal.loc + normal.scale * noise


def build_ppo(venv: RslVecEnv, cfg: PPOConfig, sampling_seed: int | None = None) -> PPO:
    """rsl_rl PPO with separate actor and critic MLPs (ELU), per :class:`PPOConfig`.

    With ``sampling_seed`` the actor samples its actions from a generator of its own
    (:class:`SeededGaussian`) instead of torch's global one.
    """
    obs = venv.get_observations()
    distribution = {"class_name": GaussianDistribution, "init_std": cfg.init_std,
                    "std_type": "log"}
    if sampling_seed is not None:
        distribution |= {"class_name": SeededGaussian, "seed": sampling_seed,
                         "device": str(venv.device)}
    actor = MLPModel(obs, OBS_GROUPS, "actor", contract.ACTION_SIZE, list(cfg.actor_hidden),
                     "elu", cfg.obs_normalization, distribution)
    critic = MLPModel(obs, OBS_GROUPS, "critic", 1, list(cfg.critic_hidden), "elu",
                      cfg.obs_normalization)
    with torch.no_grad():
        actor.mlp[-1].bias[contract.NUM_MOTORS] = cfg.init_tilt_bias
    storage = RolloutStorage("rl", venv.num_envs, cfg.horizon, obs, [contract.ACTION_SIZE],
                             venv.device)
    return PPO(actor, critic, storage, device=venv.device, num_learning_epochs=cfg.num_epochs,
               num_mini_batches=cfg.num_minibatches, clip_param=cfg.clip, gamma=cfg.gamma,
               lam=cfg.lam, value_loss_coef=cfg.value_loss_coef, entropy_coef=cfg.entropy_coef,
               learning_rate=cfg.learning_rate, max_grad_norm=cfg.max_grad_norm,
               schedule="adaptive", desired_kl=cfg.desired_kl)


class DeterministicPolicy(torch.nn.Module):
    """The exported policy, a CPU copy of the actor: observation (B, 69) -> raw action mean
    (B, 5)."""

    def __init__(self, actor: MLPModel) -> None:
        super().__init__()
        self.net = actor.as_jit().to("cpu")

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw action mean; map it with :func:`atmo_deploy.contract.map_action`."""
        return self.net(obs)
