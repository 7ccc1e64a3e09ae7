"""The decoders' noise models against torch.distributions.Normal and StudentT."""

import pytest
import torch
from torch.distributions import Normal, StudentT

from sb3_secbad.belief import BeliefVAE, gaussian_log_likelihood
from sb3_secbad.belief.vae import LOG_DOF_BOUNDS, LOG_STD_BOUNDS

OBS, ACT, CONTEXT = 3, 2, 2


def bounded(log_std):
    """The smooth clamp of a log-std to LOG_STD_BOUNDS, written out: high - softplus(high - x),
    then the same from below."""
    low, high = LOG_STD_BOUNDS
    softplus = torch.nn.functional.softplus
    return low + softplus(high - softplus(high - log_std) - low)


def bounded_dof(log_dof_minus_two):
    """The same smooth clamp to LOG_DOF_BOUNDS (of log(dof - 2))."""
    low, high = LOG_DOF_BOUNDS
    softplus = torch.nn.functional.softplus
    return low + softplus(high - softplus(high - log_dof_minus_two) - low)


def batch(n=4, extra=(5,), seed=0):
    generator = torch.Generator().manual_seed(seed)
    prev_obs, obs = torch.randn(n, OBS, generator=generator), torch.randn(n, OBS, generator=generator)
    action, reward = torch.randn(n, ACT, generator=generator), torch.randn(n, generator=generator)
    latent = torch.randn(n, *extra, 2, generator=generator)
    context = torch.randn(n, CONTEXT, generator=generator)
    return prev_obs, action, reward, obs, latent, context


def test_gaussian_log_likelihood_is_the_normal_log_density():
    target, mean, log_std = torch.randn(6, 3), torch.randn(6, 3), torch.randn(6, 3)
    expected = Normal(mean, log_std.exp()).log_prob(target).sum(-1)
    torch.testing.assert_close(gaussian_log_likelihood(target, mean, log_std), expected)
    torch.testing.assert_close(gaussian_log_likelihood(target, mean), Normal(mean, 1.0).log_prob(target).sum(-1))


@pytest.mark.parametrize("noise", ["unit", "learned", "heteroscedastic"])
def test_every_log_likelihood_is_a_normal_density_with_the_decoders_std(noise):
    torch.manual_seed(1)
    vae = BeliefVAE(OBS, ACT, context_dim=CONTEXT, latent_dim=2, hidden_size=8, decode_state=True, decoder_noise=noise)
    if noise == "learned":  # away from the initial std 1
        with torch.no_grad():
            vae.reward_log_std.fill_(-1.5)
            vae.state_log_std.copy_(torch.tensor([-1.0, 0.0, 0.5]))
            vae.context_log_std.fill_(0.3)
    prev_obs, action, reward, obs, latent, context = batch()
    predictive = vae.reward_distribution(prev_obs, action, obs, latent)
    mean, std = predictive.mean, predictive.stddev
    assert isinstance(predictive, Normal) and mean.shape == std.shape == (4, 5)
    expected = Normal(mean, std).log_prob(reward.unsqueeze(-1))
    torch.testing.assert_close(vae.reward_log_likelihood(prev_obs, action, reward, obs, latent), expected)
    torch.testing.assert_close(vae.reward_mean(prev_obs, action, obs, latent), mean)

    raw = vae.state_decoder(torch.cat([prev_obs, action], dim=-1), latent)
    if noise == "unit":
        state_mean, state_std = raw, torch.ones_like(raw)
    elif noise == "learned":
        state_mean, state_std = raw, bounded(torch.tensor([-1.0, 0.0, 0.5])).exp().expand_as(raw)
    else:
        state_mean, state_std = raw[..., :OBS], bounded(raw[..., OBS:]).exp()
    expected = Normal(state_mean, state_std).log_prob(obs.unsqueeze(1)).sum(-1)
    torch.testing.assert_close(vae.state_log_likelihood(prev_obs, action, obs, latent), expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(
        vae.transition_log_likelihood(prev_obs, action, reward, obs, latent),
        vae.reward_log_likelihood(prev_obs, action, reward, obs, latent)
        + vae.state_log_likelihood(prev_obs, action, obs, latent),
    )
    context_ll = vae.context_log_likelihood(context, latent)
    assert context_ll.shape == (4, 5) and torch.isfinite(context_ll).all()
    if noise == "unit":
        assert torch.all(std == 1.0)
    elif noise == "learned":
        torch.testing.assert_close(std, bounded(torch.tensor(-1.5)).exp().expand_as(std))
    else:  # a function of the inputs
        assert std.std() > 0


def test_student_t_log_likelihoods_are_student_t_densities_with_the_learned_scale_and_dof():
    torch.manual_seed(2)
    vae = BeliefVAE(OBS, ACT, context_dim=CONTEXT, latent_dim=2, hidden_size=8, decode_state=True, decoder_noise="student_t")
    with torch.no_grad():  # away from the initial scale 1 and dof 5
        vae.reward_log_std.fill_(-1.0)
        vae.reward_log_dof.fill_(0.5)
        vae.state_log_std.copy_(torch.tensor([-1.0, 0.0, 0.5]))
        vae.state_log_dof.copy_(torch.tensor([-1.0, 1.0, 3.0]))
    prev_obs, action, reward, obs, latent, context = batch()
    predictive = vae.reward_distribution(prev_obs, action, obs, latent)
    assert isinstance(predictive, StudentT)
    torch.testing.assert_close(predictive.df, (2.0 + bounded_dof(torch.tensor(0.5)).exp()).expand(4, 5))
    torch.testing.assert_close(predictive.scale, bounded(torch.tensor(-1.0)).exp().expand(4, 5))
    expected = StudentT(predictive.df, predictive.loc, predictive.scale).log_prob(reward.unsqueeze(-1))
    torch.testing.assert_close(vae.reward_log_likelihood(prev_obs, action, reward, obs, latent), expected)
    raw = vae.state_decoder(torch.cat([prev_obs, action], dim=-1), latent)
    dof = 2.0 + bounded_dof(torch.tensor([-1.0, 1.0, 3.0])).exp()
    expected = StudentT(dof, raw, bounded(torch.tensor([-1.0, 0.0, 0.5])).exp()).log_prob(obs.unsqueeze(1)).sum(-1)
    torch.testing.assert_close(vae.state_log_likelihood(prev_obs, action, obs, latent), expected, atol=1e-5, rtol=1e-5)
    assert torch.isfinite(vae.context_log_likelihood(context, latent)).all()
    # heavy tails: a residual of 6 scales costs far less than under the Gaussian of the same scale
    far = predictive.loc + 6.0 * predictive.scale
    assert (predictive.log_prob(far) > Normal(predictive.loc, predictive.scale).log_prob(far) + 5.0).all()


def test_heteroscedastic_student_t_reads_its_scale_from_the_head_and_its_dof_from_the_parameter():
    torch.manual_seed(3)
    noise = "heteroscedastic_student_t"
    vae = BeliefVAE(OBS, ACT, context_dim=CONTEXT, latent_dim=2, hidden_size=8, decode_state=True, decoder_noise=noise)
    assert {name for name, _ in vae.named_parameters() if "log_std" in name or "log_dof" in name} == {
        "state_log_dof",
        "reward_log_dof",
        "context_log_dof",
    }
    with torch.no_grad():  # away from the initial dof 5
        vae.reward_log_dof.fill_(0.5)
        vae.state_log_dof.copy_(torch.tensor([-1.0, 1.0, 3.0]))
    prev_obs, action, reward, obs, latent, context = batch()
    # the reward decoder's two outputs: the location, then the raw log-scale
    raw = vae.reward_decoder(torch.cat([prev_obs, action, obs], dim=-1), latent)
    assert raw.shape == (4, 5, 2)
    predictive = vae.reward_distribution(prev_obs, action, obs, latent)
    assert isinstance(predictive, StudentT)
    torch.testing.assert_close(predictive.loc, raw[..., 0])
    torch.testing.assert_close(predictive.scale, bounded(raw[..., 1]).exp())
    torch.testing.assert_close(predictive.df, (2.0 + bounded_dof(torch.tensor(0.5)).exp()).expand(4, 5))
    assert predictive.scale.std() > 0  # a function of the inputs
    expected = StudentT(predictive.df, predictive.loc, predictive.scale).log_prob(reward.unsqueeze(-1))
    torch.testing.assert_close(vae.reward_log_likelihood(prev_obs, action, reward, obs, latent), expected)
    # a noise scale of 2 doubles every scale: the density of a Student-t of twice the scale
    scales = torch.full((4,), 2.0)
    wider = StudentT(predictive.df, predictive.loc, 2.0 * predictive.scale).log_prob(reward.unsqueeze(-1))
    torch.testing.assert_close(vae.reward_log_likelihood(prev_obs, action, reward, obs, latent, scales), wider)
    state_raw = vae.state_decoder(torch.cat([prev_obs, action], dim=-1), latent)
    dof = 2.0 + bounded_dof(torch.tensor([-1.0, 1.0, 3.0])).exp()
    expected = StudentT(dof, state_raw[..., :OBS], bounded(state_raw[..., OBS:]).exp()).log_prob(obs.unsqueeze(1)).sum(-1)
    torch.testing.assert_close(vae.state_log_likelihood(prev_obs, action, obs, latent), expected, atol=1e-5, rtol=1e-5)
    assert torch.isfinite(vae.context_log_likelihood(context, latent)).all()


def test_learned_std_is_a_parameter_only_when_learned_and_is_bounded():
    unit = BeliefVAE(OBS, ACT, context_dim=CONTEXT, latent_dim=2, hidden_size=8)
    assert not any("log_std" in name for name, _ in unit.named_parameters())
    learned = BeliefVAE(OBS, ACT, context_dim=CONTEXT, latent_dim=2, hidden_size=8, decoder_noise="learned")
    assert {name for name, _ in learned.named_parameters() if "log_std" in name} == {"reward_log_std", "context_log_std"}
    with torch.no_grad():
        learned.reward_log_std.fill_(-100.0)  # a deterministic reward would push it there
    prev_obs, action, reward, obs, latent, _ = batch()
    std = learned.reward_distribution(prev_obs, action, obs, latent).stddev
    assert torch.all(std >= torch.tensor(LOG_STD_BOUNDS[0]).exp() * 0.99)
    assert torch.isfinite(learned.reward_log_likelihood(prev_obs, action, reward, obs, latent)).all()


def test_decoder_noise_must_be_known():
    with pytest.raises(
        ValueError,
        match=r"decoder_noise: expected one of \['unit', 'learned', 'heteroscedastic', 'student_t', "
        r"'heteroscedastic_student_t'\], got 'fixed'",
    ):
        BeliefVAE(OBS, ACT, decoder_noise="fixed")
