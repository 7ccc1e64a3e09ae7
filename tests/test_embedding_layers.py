"""The encoder's joint transition features (``embedding_layers``): against a direct computation, the
online step against the batch encoding, the error message, and the option through SeCBADPPO."""

import pytest
import torch
from test_secbad_ppo import grid_env, small_model, trains_and_reloads

from sb3_secbad.belief import BeliefVAE


def test_the_gru_input_is_the_mlp_of_the_concatenated_embeddings():
    torch.manual_seed(0)
    vae = BeliefVAE(5, 3, latent_dim=2, state_embedding=6, action_embedding=4, reward_embedding=2, embedding_layers=(9, 7))
    obs, action, reward = torch.randn(8, 5), torch.randn(8, 3), torch.randn(8)
    linear = torch.nn.functional.linear
    parts = [
        torch.relu(linear(obs, vae.state_embed[0].weight, vae.state_embed[0].bias)),
        torch.relu(linear(action, vae.action_embed[0].weight, vae.action_embed[0].bias)),
        torch.relu(linear(reward[:, None], vae.reward_embed[0].weight, vae.reward_embed[0].bias)),
    ]
    first, second = vae.transition_layers
    assert (first.in_features, first.out_features, second.out_features) == (12, 9, 7)
    direct = torch.relu(linear(torch.relu(linear(torch.cat(parts, 1), first.weight, first.bias)), second.weight, second.bias))
    torch.testing.assert_close(vae.embed(obs, action, reward), direct)
    assert vae.gru.input_size == 7
    # without the option: the paper's concatenation, no layers
    paper = BeliefVAE(5, 3, latent_dim=2, state_embedding=6, action_embedding=4, reward_embedding=2)
    assert len(paper.transition_layers) == 0 and paper.gru.input_size == 12
    assert paper.embed(obs, action, reward).shape == (8, 12)


def test_the_online_step_equals_the_batch_encoding_with_the_layers():
    torch.manual_seed(1)
    vae = BeliefVAE(4, 2, latent_dim=3, embedding_layers=(16,))
    obs, action, reward = torch.randn(6, 4), torch.randn(6, 2), torch.randn(6)
    inputs = vae.embed(obs, action, reward)
    batch = vae.encode_sequences(inputs.unsqueeze(0))[0]
    hidden = vae.initial_hidden(1)
    with torch.no_grad():
        for t in range(6):
            hidden = vae.advance(hidden, vae.embed(obs[t : t + 1], action[t : t + 1], reward[t : t + 1]))
            torch.testing.assert_close(hidden[0], batch[t], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("layers", [(0,), (8, -1), ("8",), (2.5,)])
def test_bad_embedding_layers_name_the_argument(layers):
    with pytest.raises(ValueError, match=r"embedding_layers: expected a sequence of integers >= 1, got "):
        BeliefVAE(4, 2, embedding_layers=layers)


def test_secbad_ppo_trains_saves_and_loads_with_embedding_layers(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20), vae_kwargs=dict(embedding_layers=(12,)))

    def first_layer(model):
        return [model.policy.vae.transition_layers[0].weight]

    loaded = trains_and_reloads(model, first_layer, tmp_path, "joint_embedding")
    assert loaded.policy.vae.embedding_layers == (12,)
