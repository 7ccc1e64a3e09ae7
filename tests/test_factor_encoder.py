"""The product-of-factors encoder (``encoder="factors"``) and a change head that reads the belief:
the belief against the prior-times-factors density summed on a grid, the online step against the
batch encoding, the segment reset, the head's input, the error messages, and the options through
SeCBADPPO with the trajectory posterior."""

import numpy as np
import pytest
import torch
from test_secbad_ppo import grid_env, small_model, trains_and_reloads

from sb3_secbad.belief import BeliefVAE, TrajectoryBatch, encode_segments
from sb3_secbad.belief.vae import LOGVAR_BOUNDS, GaussianFactorEncoder, soft_clamp


def grid_posterior(information: np.ndarray, precisions: np.ndarray, half_width: float = 8.0, points: int = 801):
    """Mean and marginal variances of the density ``N(c; 0, I) prod_i exp(h_i . c - c^T P_i c / 2)``
    in two dimensions, by summing it over a grid (no linear algebra): ``information (n, 2)``,
    ``precisions (n, 2, 2)``."""
    axis = np.linspace(-half_width, half_width, points)
    c = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1)  # (points, points, 2)
    log_density = -0.5 * (c**2).sum(-1)
    for h, precision in zip(information, precisions):
        log_density += c @ h - 0.5 * np.einsum("...i,ij,...j->...", c, precision, c)
    weight = np.exp(log_density - log_density.max())
    weight /= weight.sum()
    mean = (weight[..., None] * c).reshape(-1, 2).sum(0)
    variance = (weight[..., None] * (c - mean) ** 2).reshape(-1, 2).sum(0)
    return mean, variance


def test_the_belief_is_the_normalised_product_of_the_prior_and_the_factors():
    """Against the density summed on a grid: the state ``(sum h, sum W W^T)`` after n transitions
    must give the mean and marginal variances of N(0, I) times the n factors."""
    torch.manual_seed(0)
    n = 7
    encoder = GaussianFactorEncoder(input_dim=5, latent_dim=2, rank=1).double()
    features = torch.randn(n, 5, dtype=torch.float64)
    with torch.no_grad():
        increments = encoder.increment(features)
        out = encoder.head(features)
    information, loadings = out[:, :2].numpy(), out[:, 2:].reshape(n, 2, 1).numpy()
    precisions = loadings @ loadings.transpose(0, 2, 1)
    np.testing.assert_allclose(increments[:, 2:].numpy(), precisions.reshape(n, 4), rtol=1e-12)
    for steps in (1, 3, n):
        with torch.no_grad():
            mean, variance = encoder.posterior(increments[:steps].sum(0))
        expected_mean, expected_variance = grid_posterior(information[:steps], precisions[:steps])
        np.testing.assert_allclose(mean.numpy(), expected_mean, atol=1e-8)
        np.testing.assert_allclose(variance.numpy(), expected_variance, atol=1e-8)
    # no transition: the prior N(0, I)
    mean, variance = encoder.posterior(torch.zeros(encoder.state_size, dtype=torch.float64))
    assert torch.equal(mean, torch.zeros(2, dtype=torch.float64)) and torch.equal(variance, torch.ones(2, dtype=torch.float64))


def test_latent_params_read_the_factors_with_the_prior_at_count_zero():
    torch.manual_seed(1)
    vae = BeliefVAE(4, 2, latent_dim=3, encoder="factors", factor_rank=1)
    assert vae.hidden_size == 3 + 9 and not hasattr(vae, "gru")
    inputs = vae.embed(torch.randn(5, 4), torch.randn(5, 2), torch.randn(5))
    state = vae.encode_sequences(inputs.unsqueeze(0))[0]
    with torch.no_grad():
        mean, logvar = vae.latent_params(state, torch.arange(1.0, 6.0))
        direct_mean, direct_variance = vae.factors.posterior(state)
        torch.testing.assert_close(mean, direct_mean)
        torch.testing.assert_close(logvar, soft_clamp(direct_variance.log(), *LOGVAR_BOUNDS))
        # the belief sharpens with every transition: variances never grow
        assert bool((logvar[1:] <= logvar[:-1] + 1e-6).all()) and bool((logvar < 0).all())
        mean, logvar = vae.latent_params(state[:1], torch.zeros(1))
    assert torch.equal(mean, torch.zeros(1, 3)) and torch.equal(logvar, torch.zeros(1, 3))


def test_the_online_step_equals_the_batch_encoding_and_restarts_at_a_segment_start():
    torch.manual_seed(2)
    vae = BeliefVAE(4, 2, latent_dim=3, encoder="factors")
    steps = 9
    batch = TrajectoryBatch(
        obs=torch.randn(1, steps, 4),
        actions=torch.randn(1, steps, 2),
        rewards=torch.randn(1, steps),
        contexts=None,
        episode_length=torch.tensor([steps]),
    )
    segment_start = torch.zeros(1, steps, dtype=torch.bool)
    segment_start[0, [0, 5]] = True
    with torch.no_grad():
        mean, logvar, count = encode_segments(vae, batch, segment_start)
        hidden = vae.initial_hidden(1)
        for row in range(1, steps):
            if segment_start[0, row]:  # row 5's transition (from row 4) is its segment's first
                hidden = vae.initial_hidden(1)
            # the transition into row `row`: s_row, a_{row-1}, r_{row-1}
            obs, action, reward = batch.obs[0, row], batch.actions[0, row - 1], batch.rewards[0, row - 1]
            hidden = vae.advance(hidden, vae.embed(obs[None], action[None], reward[None]))
            online_mean, online_logvar = vae.latent_params(hidden, count[0, row : row + 1])
            torch.testing.assert_close(online_mean[0], mean[0, row], atol=1e-5, rtol=1e-4)
            torch.testing.assert_close(online_logvar[0], logvar[0, row], atol=1e-5, rtol=1e-4)
    assert count[0].tolist() == [0, 1, 2, 3, 4, 1, 2, 3, 4]


@pytest.mark.parametrize("encoder", ["gru", "factors"])
def test_a_head_that_reads_the_belief_sees_its_mean_log_variance_and_count(encoder):
    """``change_head_input="belief"``: the head's candidate input is ``(mean, logvar, log(1 + count))``
    of :meth:`latent_params` (the prior's (0, 0) for an empty segment), whatever the encoder's state
    size, and the gradient reaches the encoder through the belief."""
    torch.manual_seed(3)
    vae = BeliefVAE(4, 2, latent_dim=3, hidden_size=16, encoder=encoder, change_head=True, change_head_input="belief")
    assert vae.change_decoder.latent_layer.in_features == 2 * 3 + 1
    inputs = vae.embed(torch.randn(2, 6, 4), torch.randn(2, 6, 2), torch.randn(2, 6))
    hidden = vae.encode_sequences(inputs)[:, -1:].expand(-1, 3, -1)  # (2 envs, 3 candidates, H)
    count = torch.tensor([[0.0, 2.0, 6.0], [6.0, 1.0, 0.0]])
    prev_obs, obs, action, reward = torch.randn(2, 4), torch.randn(2, 4), torch.randn(2, 2), torch.randn(2)
    logit = vae.change_logit(prev_obs, action, reward, obs, hidden, count)
    mean, logvar = vae.latent_params(hidden, count)
    assert torch.all(mean[count == 0] == 0.0) and torch.all(logvar[count == 0] == 0.0)
    state = torch.cat([mean, logvar, torch.log1p(count).unsqueeze(-1)], dim=-1)
    direct = vae.change_decoder(torch.cat([prev_obs, action, reward.unsqueeze(-1), obs], dim=-1), state)[..., 0]
    torch.testing.assert_close(logit, direct)
    logit.sum().backward()
    encoder_weight = vae.factors.head.weight if encoder == "factors" else vae.gru.weight_ih_l0
    assert encoder_weight.grad is not None and bool(encoder_weight.grad.abs().sum() > 0)
    # the default reads the encoder state itself
    default = BeliefVAE(4, 2, latent_dim=3, hidden_size=16, encoder=encoder, change_head=True)
    assert default.change_decoder.latent_layer.in_features == vae.hidden_size + 1


def test_bad_encoder_arguments_name_the_argument():
    with pytest.raises(ValueError, match=r"encoder: expected one of \['gru', 'factors'\], got 'lstm'"):
        BeliefVAE(4, 2, encoder="lstm")
    with pytest.raises(ValueError, match=r"factor_rank: expected an integer in \[1, latent_dim=3\], got 4"):
        BeliefVAE(4, 2, latent_dim=3, encoder="factors", factor_rank=4)
    with pytest.raises(ValueError, match=r"change_head_input: expected one of \['encoder_state', 'belief'\], got 'mean'"):
        BeliefVAE(4, 2, change_head=True, change_head_input="mean")


@pytest.mark.parametrize("head_input", ["encoder_state", "belief"])
def test_secbad_ppo_trains_saves_and_loads_with_the_factor_encoder(tmp_path, head_input):
    model = small_model(
        env=grid_env(max_episode_steps=20),
        vae_kwargs=dict(encoder="factors", factor_rank=1, change_head_input=head_input),
        change_head=True,
    )
    loaded = trains_and_reloads(model, lambda model: [model.policy.vae.factors.head.weight], tmp_path, "factors")
    assert loaded.policy.vae.encoder == "factors" and loaded.policy.vae.factors.rank == 1
    assert loaded.policy.vae.change_head_input == head_input
