"""The overlapped loop (``ppo.overlap_update``): each update trains on the rollout that the
policy from before the previous update collected, re-anchored at the learner (its critic's
advantages, its policy's log-probabilities, importance weights), and the learner alone
learns."""

import time

import torch

from atmo_deploy.train.config import config_from_dict
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import AtmoEnv
from atmo_deploy.train.ppo import RslVecEnv, build_ppo
from atmo_deploy.train.runner import OverlappedIterations
from atmo_deploy.vehicle import load_vehicle

VEHICLE_ENVS, HORIZON = 32, 8
CONFIG = config_from_dict({"env": {"num_envs": VEHICLE_ENVS, "nthread": 1},
                           "ppo": {"horizon": HORIZON, "overlap_update": True}})


def stored_means(alg, actor):
    """The action means ``actor`` gives on the observations in ``alg``'s storage, (T, N, 5)."""
    obs = alg.storage.observations
    with torch.inference_mode():
        return actor(obs.flatten(0, 1)).reshape(HORIZON, VEHICLE_ENVS, -1)


def snapshot(venv, learner):
    """A copy of the learner's actor (weights and normaliser) as it is now."""
    actor = build_ppo(venv, CONFIG.ppo).actor
    actor.load_state_dict(learner.actor.state_dict())
    return actor


def test_overlapped_update_trains_on_the_rollout_of_the_policy_before_it():
    vehicle = load_vehicle(None)
    torch.manual_seed(0)
    venv = RslVecEnv(AtmoEnv(vehicle, CONFIG.env, CONFIG.reward, default_ranges(vehicle), seed=0))
    learner = build_ppo(venv, CONFIG.ppo)
    learner.train_mode()
    initial = snapshot(venv, learner)
    loop = OverlappedIterations(learner, venv, CONFIG.ppo)
    try:
        first = loop(venv.get_observations(), HORIZON)
        # The first iteration also collects the rollout its update trains on.
        assert first.env_steps == 2 * VEHICLE_ENVS * HORIZON
        assert set(first.losses) and all(torch.isfinite(torch.tensor(v)) for v in
                                         first.losses.values())
        # That update changed the learner; the rollout now stored was collected meanwhile by
        # the initial policy, whose action means the storage holds.
        assert not torch.allclose(stored_means(learner, learner.actor),
                                  learner.storage.distribution_params[0])
        torch.testing.assert_close(stored_means(learner, initial),
                                   learner.storage.distribution_params[0])
        after_first = snapshot(venv, learner)
        second = loop(first.obs, HORIZON)
        assert second.env_steps == VEHICLE_ENVS * HORIZON
        assert second.wait_s >= 0.0 and second.update_s > 0.0
        # One update of lag: the second rollout comes from the weights after the first update.
        torch.testing.assert_close(stored_means(learner, after_first),
                                   learner.storage.distribution_params[0])
        assert learner.storage.step == HORIZON  # full, for the next update
        assert loop.collector.storage.step == 0  # the learner's cleared one, for the next fill
        # The next update is anchored at the learner as it is, not at the copy that acted.
        assert loop.bootstrap_obs is second.obs  # the returns bootstrap from the next state
        storage = learner.storage
        acting_log_prob = storage.actions_log_prob.clone()
        acting_std = storage.distribution_params[1].clone()
        acting_values = storage.values.clone()
        loop._reanchor()
        torch.testing.assert_close(stored_means(learner, learner.actor),
                                   storage.distribution_params[0])
        assert not torch.allclose(acting_std, storage.distribution_params[1])
        with torch.inference_mode():
            obs = storage.observations.flatten(0, 1)
            learner.actor(obs, stochastic_output=True)
            learner_log_prob = learner.actor.get_output_log_prob(storage.actions.flatten(0, 1))
            torch.testing.assert_close(storage.actions_log_prob.flatten(), learner_log_prob)
            # The values are the learner's critic's, not the acting copy's.
            torch.testing.assert_close(storage.values.flatten(), learner.critic(obs).flatten())
            assert not torch.allclose(acting_values, storage.values)
            # Each advantage is the learner's GAE times min(pi_learner / pi_acting, 2).
            weighted = storage.advantages.clone()
            learner.compute_returns(second.obs)
            weight = torch.exp(learner_log_prob.view_as(acting_log_prob) - acting_log_prob)
            assert weight.std() > 1e-3  # the two policies differ, so the weights do
            torch.testing.assert_close(weighted, storage.advantages * weight.clamp(max=2.0))
    finally:
        loop.close()


def learner_after(iterations: int, update_delay_s: float) -> dict[str, torch.Tensor]:
    """The learner's actor weights after ``iterations`` overlapped iterations from seed 0, with
    each update held back ``update_delay_s`` before it starts (its draws then come after the
    whole rollout's instead of among them)."""
    vehicle = load_vehicle(None)
    torch.manual_seed(0)
    venv = RslVecEnv(AtmoEnv(vehicle, CONFIG.env, CONFIG.reward, default_ranges(vehicle), seed=0))
    learner = build_ppo(venv, CONFIG.ppo)
    learner.train_mode()
    loop = OverlappedIterations(learner, venv, CONFIG.ppo, seed=0)
    update = loop._update

    def held_back():
        time.sleep(update_delay_s)
        return update()

    loop._update = held_back
    try:
        obs = venv.get_observations()
        for _ in range(iterations):
            obs = loop(obs, HORIZON).obs
    finally:
        loop.close()
    return {k: v.clone() for k, v in learner.actor.state_dict().items()}


def test_a_seeded_overlapped_run_repeats_whatever_the_threads_timing():
    # The collector samples from its own generator, so the update thread's draws from torch's
    # global one (minibatch permutations) cannot interleave with its actions differently.
    prompt, late = learner_after(3, 0.0), learner_after(3, 0.15)
    for name, weights in prompt.items():
        torch.testing.assert_close(weights, late[name], rtol=0, atol=0, msg=name)
