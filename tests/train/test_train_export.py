"""Policy bundle round trip: ONNX and TorchScript equal torch, metadata checks, RLController."""

import json
import shutil

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from atmo_deploy import contract
from atmo_deploy.control import VehicleState
from atmo_deploy.errors import AtmoError
from atmo_deploy.policy import RLController, load_policy
from atmo_deploy.train import cli
from atmo_deploy.train.config import EnvConfig, PPOConfig, RewardConfig
from atmo_deploy.train.domain import default_ranges
from atmo_deploy.train.env import CRITIC_OBS_SIZE, AtmoEnv
from atmo_deploy.train.export import bundle_metadata, export_bundle
from atmo_deploy.train.ppo import DeterministicPolicy, build_ppo
from atmo_deploy.vehicle import load_vehicle

VEHICLE = load_vehicle(None)


class FewEnvs:
    num_envs = 4
    device = "cpu"

    def get_observations(self):
        return TensorDict({"policy": torch.zeros(4, contract.OBS_SIZE),
                           "critic": torch.zeros(4, CRITIC_OBS_SIZE)}, batch_size=[4])


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    torch.manual_seed(0)
    alg = build_ppo(FewEnvs(), PPOConfig())
    # Non-trivial normaliser statistics, so the export must carry them.
    data = torch.randn(512, contract.OBS_SIZE) * 3.0 + 1.0
    alg.actor.update_normalization(TensorDict({"policy": data}, batch_size=[512]))
    policy = DeterministicPolicy(alg.get_policy()).eval()
    out = tmp_path_factory.mktemp("bundle") / "policy"
    export_bundle(policy, out, bundle_metadata(0.02, -1.0, note="test"))
    return policy, out


def test_onnx_and_torchscript_match_torch_within_1e5(bundle):
    policy, out = bundle
    obs = np.random.default_rng(0).normal(size=(7, contract.OBS_SIZE)).astype(np.float32) * 2
    with torch.no_grad():
        expected = policy(torch.from_numpy(obs)).numpy()
    assert np.abs(expected).max() > 0.05  # a real network, not zeros
    onnx = load_policy(out)
    script = load_policy(out / "policy.pt")
    assert (onnx.backend, script.backend) == ("onnxruntime", "torchscript")
    np.testing.assert_allclose(onnx(obs), expected, atol=1e-5)
    np.testing.assert_allclose(script(obs), expected, atol=1e-5)
    np.testing.assert_allclose(onnx(obs[:1]), expected[:1], atol=1e-5)  # dynamic batch
    meta = json.loads((out / "policy.json").read_text())
    assert meta["layout"] == "atmo-obs-v1" and meta["obs_size"] == 69
    assert meta["action_size"] == 5 and meta["control_period"] == 0.02
    assert meta["action_mapping"]["tilt_rate_min"] == -1.0
    assert [f["slice"] for f in meta["observation_fields"]][:2] == [[0, 3], [3, 12]]


@pytest.mark.parametrize("key,value,message", [
    ("layout", "atmo-obs-v0", "layout is 'atmo-obs-v0' but this code expects 'atmo-obs-v1'"),
    ("obs_size", 70, "obs_size is 70"),
    ("layout_version", 2, "layout_version is 2"),
])
def test_mismatched_metadata_fails_with_one_clear_line(bundle, tmp_path, key, value, message,
                                                       capsys):
    _, out = bundle
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    meta = json.loads((bad / "policy.json").read_text())
    meta[key] = value
    (bad / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(AtmoError, match=message):
        load_policy(bad)
    code = cli.main(["eval", "--policy", str(bad), "--episodes", "2"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("atmo-train: error:") and message in err
    assert err.count("\n") == 1


def test_missing_metadata_and_missing_files(bundle, tmp_path):
    _, out = bundle
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(out / "policy.onnx", lone / "policy.onnx")
    with pytest.raises(AtmoError, match=r"policy\.json"):
        load_policy(lone / "policy.onnx")
    with pytest.raises(AtmoError, match="no such policy"):
        load_policy(tmp_path / "nowhere")


def test_a_run_directory_loads_as_its_exported_bundle(bundle, tmp_path):
    _, out = bundle
    shutil.copytree(out, tmp_path / "run" / "policy")
    assert load_policy(tmp_path / "run").metadata == load_policy(out).metadata


def test_rl_controller_observation_equals_the_training_env(bundle):
    _, out = bundle
    env = AtmoEnv(VEHICLE, EnvConfig(num_envs=1, nthread=1, observation_noise=False,
                                     max_delay_steps=0), RewardConfig(),
                  default_ranges(VEHICLE), seed=0)
    controller = RLController(out, VEHICLE)
    assert controller.name == "rl" and controller.control_period == 0.02
    controller.reset()
    obs = env.observations()[0]
    for _ in range(3):
        ix = env.index
        qpos, qvel = env._qpos[0], env._qvel[0]
        state = VehicleState(time_s=0.0, position_enu=qpos[0:3].copy(),
                             quat_enu_flu=qpos[3:7].copy(), velocity_enu=qvel[0:3].copy(),
                             rates_flu=qvel[3:6].copy(), tilt_rad=float(qpos[ix.tilt_qpos[0]]),
                             goal_enu=env.spec.goal_enu[0].copy())
        np.testing.assert_allclose(controller.observation(state), obs, atol=1e-6)
        command = controller.act(state)
        assert command.is_valid() and controller.infer_us > 0.0
        obs = env.step(controller.last_raw_action[None]).policy_obs
    controller.reset()
    np.testing.assert_array_equal(controller.history.values, 0.0)
