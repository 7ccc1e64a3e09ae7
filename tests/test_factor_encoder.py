"""The product-of-factors encoder (``encoder="factors"``) and a change head that reads the belief:
the belief against the prior-times-factors density summed on a grid, the online step against the
batch encoding, the segment reset, the head's input, the error messages, and the options through
SeCBADPPO with the trajectory posterior."""

import numpy as np
import pytest
import torch
from test_secbad_ppo import grid_env, small_model, trains_and_reloads

from sb3_secbad.belief import BeliefVAE, OnlineBeliefEstimator, TrajectoryBatch, encode_segments
from sb3_secbad.belief.vae import LOG_STD_BOUNDS, LOGVAR_BOUNDS, GaussianFactorEncoder, soft_clamp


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


@pytest.mark.parametrize("options", [dict(encoder="factors"), dict(encoder="reward_factors", encode_previous_state=True)])
def test_the_online_step_equals_the_batch_encoding_and_restarts_at_a_segment_start(options):
    torch.manual_seed(2)
    vae = BeliefVAE(4, 2, latent_dim=3, **options)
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
            prev_obs = batch.obs[0, row - 1 : row]
            hidden = vae.advance(hidden, vae.embed(obs[None], action[None], reward[None], prev_obs))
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


def test_the_reward_factor_is_the_likelihood_of_a_reward_linear_in_the_context():
    """Against the density summed on a grid, written with the likelihood itself: the state after n
    transitions must give N(0, I) times the free factors times prod_i N(r_i; b_i + g_i . c, sigma_i^2),
    with ``(g / sigma, b, log sigma)`` the reward factor's MLP of the inputs other than the reward."""
    torch.manual_seed(4)
    n = 6
    encoder = GaussianFactorEncoder(input_dim=5, latent_dim=2, rank=1, reward_input_dim=3).double()
    assert encoder.features_size == 5 + 3 + 1 and encoder.state_size == 2 + 4
    features = torch.randn(n, encoder.features_size, dtype=torch.float64)
    with torch.no_grad():
        state = encoder.increment(features).sum(0)
        free = encoder.head(features[:, :5]).numpy()
        params = encoder.reward_factor(features[:, 5:8]).numpy()
    information, loadings = free[:, :2], free[:, 2:].reshape(n, 2, 1)
    sigma = np.exp(soft_clamp(torch.as_tensor(params[:, 3]), *LOG_STD_BOUNDS).numpy())
    slope, offset, reward = params[:, :2] * sigma[:, None], params[:, 2], features[:, -1].numpy()
    axis = np.linspace(-8.0, 8.0, 801)
    c = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1)
    log_density = -0.5 * (c**2).sum(-1)
    for i in range(n):
        precision = loadings[i] @ loadings[i].T
        log_density += c @ information[i] - 0.5 * np.einsum("...i,ij,...j->...", c, precision, c)
        log_density += -0.5 * ((reward[i] - offset[i] - c @ slope[i]) / sigma[i]) ** 2
    weight = np.exp(log_density - log_density.max())
    weight /= weight.sum()
    expected_mean = (weight[..., None] * c).reshape(-1, 2).sum(0)
    expected_variance = (weight[..., None] * (c - expected_mean) ** 2).reshape(-1, 2).sum(0)
    with torch.no_grad():
        mean, variance = encoder.posterior(state)
    np.testing.assert_allclose(mean.numpy(), expected_mean, atol=1e-8)
    np.testing.assert_allclose(variance.numpy(), expected_variance, atol=1e-8)


def direct_factor_state(vae, transitions):
    """The reward-factor encoder's state after ``transitions`` (prev_obs, action, reward, obs),
    recomputed with the modules called one by one and the factors written out."""
    state = torch.zeros(vae.hidden_size)
    d = vae.latent_dim
    for prev_obs, action, reward, obs in transitions:
        state_part, action_part = vae.state_embed(obs), vae.action_embed(action)
        reward_part, previous_part = vae.reward_embed(reward.reshape(1)), vae.previous_state_embed(prev_obs)
        free = vae.factors.head(torch.cat([state_part, action_part, reward_part, previous_part]))
        params = vae.factors.reward_factor(torch.cat([state_part, action_part, previous_part]))
        sensitivity, offset = params[:d], params[d]
        sigma = torch.exp(soft_clamp(params[d + 1], *LOG_STD_BOUNDS))
        loadings = torch.cat([free[d:].reshape(d, vae.factors.rank), sensitivity.unsqueeze(1)], dim=1)
        information = free[:d] + sensitivity * (reward - offset) / sigma
        state = state + torch.cat([information, (loadings @ loadings.T).flatten()])
    return state


def test_the_online_estimator_sums_the_factors_of_each_candidate_with_the_previous_state():
    """``encoder="reward_factors"`` with ``encode_previous_state``: every candidate's state in the
    online estimator is the direct sum of its transitions' factors, each read with its own s_{t-1}
    (a state shifted by one step would differ), and a missing s_{t-1} is a clear error."""
    torch.manual_seed(5)
    vae = BeliefVAE(3, 2, latent_dim=3, encoder="reward_factors", factor_rank=1, encode_previous_state=True)
    estimator = OnlineBeliefEstimator(vae, 2, 0.1, n_samples=3, top_k=4)
    generator = torch.Generator().manual_seed(6)
    obs = torch.randn(13, 2, 3, generator=generator)
    actions, rewards = torch.randn(12, 2, 2, generator=generator), torch.randn(12, 2, generator=generator)
    start = torch.zeros(12, 2, dtype=torch.bool)
    start[0] = True
    with torch.no_grad():
        for t in range(12):
            estimator.step(obs[t], actions[t], rewards[t], obs[t + 1], start[t], generator=generator)
            for env in range(2):
                for slot in torch.nonzero(estimator.filter.lengths[env] > 0).flatten().tolist():
                    count = int(estimator.count[env, slot])
                    history = [(obs[q, env], actions[q, env], rewards[q, env], obs[q + 1, env]) for q in range(1, t + 1)]
                    expected = direct_factor_state(vae, history[len(history) - count :])
                    torch.testing.assert_close(estimator.hidden[env, slot], expected, atol=1e-5, rtol=1e-5)
    assert int(estimator.count.max()) == 11
    with pytest.raises(ValueError, match=r"prev_obs: this encoder reads s_\{t-1\} \(encode_previous_state=True\), got None"):
        vae.embed(obs[1], actions[0], rewards[0])


def test_bad_encoder_arguments_name_the_argument():
    with pytest.raises(ValueError, match=r"encoder: expected one of \['gru', 'factors', 'reward_factors'\], got 'lstm'"):
        BeliefVAE(4, 2, encoder="lstm")
    with pytest.raises(ValueError, match=r"factor_rank: expected an integer in \[1, latent_dim=3\], got 4"):
        BeliefVAE(4, 2, latent_dim=3, encoder="factors", factor_rank=4)
    with pytest.raises(ValueError, match=r"change_head_input: expected one of \['encoder_state', 'belief'\], got 'mean'"):
        BeliefVAE(4, 2, change_head=True, change_head_input="mean")


@pytest.mark.parametrize(
    "head_input, encoder, previous",
    [("encoder_state", "factors", False), ("belief", "factors", False), ("encoder_state", "reward_factors", True)],
)
def test_secbad_ppo_trains_saves_and_loads_with_the_factor_encoder(tmp_path, head_input, encoder, previous):
    model = small_model(
        env=grid_env(max_episode_steps=20),
        vae_kwargs=dict(encoder=encoder, factor_rank=1, change_head_input=head_input, encode_previous_state=previous),
        change_head=True,
    )
    loaded = trains_and_reloads(model, lambda model: [model.policy.vae.factors.head.weight], tmp_path, "factors")
    assert loaded.policy.vae.encoder == encoder and loaded.policy.vae.factors.rank == 1
    assert loaded.policy.vae.change_head_input == head_input and loaded.policy.vae.encode_previous_state == previous
