"""The policy, the VAE and the rollout estimator on each available torch device (CUDA where a GPU is
present), the envs on the CPU: rollouts, the VAE update, ``predict``, and save on one device, load on
the other and back."""

import numpy as np
import pytest
import torch
from conftest import DEVICES
from stable_baselines3.common.env_util import make_vec_env
from test_secbad_ppo import grid_env, rollout_actions, small_model

import envs
from sb3_secbad import FANSPPO, SeCBADPPO, VariBADPPO


def tensors_on(device: str, *tensors: torch.Tensor) -> bool:
    return all(tensor.device.type == device for tensor in tensors)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(
    "algo, options",
    [
        (SeCBADPPO, dict(segment_source="context", exploration_bonus=0.1)),
        (SeCBADPPO, dict(segment_source="trajectory", decoder_noise="learned")),
        (VariBADPPO, dict(decode_state=True)),
        (FANSPPO, dict()),
    ],
)
def test_training_predict_and_save_load_across_devices(tmp_path, device, algo, options):
    # 20-step episodes: each 32-step rollout finishes some, so the VAE trains on them
    model = small_model(algo, env=grid_env(max_episode_steps=20), device=device, **options)
    initial_vae = [parameter.detach().cpu().clone() for parameter in model.policy.vae.parameters()]
    model.learn(2 * model.n_steps * model.n_envs)  # two rollouts, each followed by the VAE and PPO updates
    estimator = model.env.estimator
    parameters = [*model.policy.parameters(), *model.policy.vae.parameters()]
    assert tensors_on(device, *parameters, estimator.hidden, estimator.count, estimator.filter.log_posterior)
    assert len(model.vae_buffer.episodes) > 0  # the rollouts' episodes reached the VAE buffer (on the CPU)
    trained_vae = [parameter.detach().cpu() for parameter in model.policy.vae.parameters()]
    assert any(not torch.equal(before, after) for before, after in zip(initial_vae, trained_vae))
    actions, state = rollout_actions(model, seed=5, n_steps=30)
    assert tensors_on(device, state.estimator.hidden, state.previous_obs)

    model.save(tmp_path / "model")
    for other in ("cpu", device):  # load on the CPU, then back on the training device
        loaded = algo.load(tmp_path / "model", device=other)
        assert tensors_on(other, *loaded.policy.parameters(), *loaded.policy.vae.parameters())
        np.testing.assert_array_equal(rollout_actions(loaded, seed=5, n_steps=30)[0], actions)


@pytest.mark.parametrize("device", DEVICES)
def test_continuous_actions_and_state_normaliser_on_device(device):
    model = SeCBADPPO(
        "SeCBADPolicy",
        make_vec_env("SeCBAD-CheetahVel-v0", n_envs=2, seed=0, wrapper_class=envs.PreviousRewardObservation),
        n_steps=16,
        batch_size=32,
        latent_dim=2,
        top_k=4,
        vae_batch_size=2,
        n_elbo=4,
        n_decode=4,
        normalize_states=True,
        seed=0,
        device=device,
    )
    model.learn(2 * 16 * model.n_envs)
    assert tensors_on(device, model.policy.state_normalizer.mean, model.policy.belief_normalizer.var)
    assert model.policy.state_normalizer.count.item() > 1
