"""Numerics and bad input: bounded log-variances, a posterior that survives impossible data, clear
errors for NaN/inf inputs, and a per-step width that is bounded by the episode, not the run."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_secbad_ppo import small_model

import envs
from sb3_secbad.belief import BeliefVAE, OnlineBeliefEstimator, TrajectoryBatch, segment_elbo
from sb3_secbad.belief.vae import LOGVAR_BOUNDS, soft_clamp
from sb3_secbad.inference import SegmentLengthFilter


def test_soft_clamp_bounds_values_keeps_the_middle_and_has_gradients():
    values = torch.tensor([-1e6, -30.0, -2.0, 0.0, 1.0, 40.0, 1e6], requires_grad=True)
    low, high = LOGVAR_BOUNDS
    clamped = soft_clamp(values, low, high)
    assert bool((clamped >= low).all()) and bool((clamped <= high).all())
    # well inside the range: the identity up to softplus(-distance to the nearest bound)
    assert float(clamped[2].detach()) == pytest.approx(
        -2.0, abs=float(torch.nn.functional.softplus(torch.tensor(-7.0))) * 1.01
    )
    clamped.sum().backward()
    assert bool((values.grad[1:-1] > 0).all())


def test_huge_logvar_heads_keep_the_elbo_and_the_predictive_finite():
    torch.manual_seed(0)
    vae = BeliefVAE(2, 1, context_dim=1, latent_dim=2, hidden_size=8)
    with torch.no_grad():
        vae.logvar_head.bias.fill_(1e4)  # exp(1e4) is inf without the bound
    hidden = torch.randn(3, 8)
    _, logvar = vae.latent_params(hidden, torch.ones(3))
    assert float(logvar.detach().max()) <= LOGVAR_BOUNDS[1]
    estimator = OnlineBeliefEstimator(vae, 2, 0.1, max_segment_length=10, n_samples=3)
    for step in range(4):
        prev, obs = torch.randn(2, 2), torch.randn(2, 2)
        log_predictive = estimator.transition_log_predictive(prev, torch.randn(2, 1), torch.randn(2), obs)
        assert bool(torch.isfinite(log_predictive).all())
        estimator.step(prev, torch.randn(2, 1), torch.randn(2), obs, episode_start=torch.tensor([step == 0] * 2))
    with torch.no_grad():
        vae.logvar_head.bias.fill_(-1e4)  # the KL divides by exp(prior_logvar)
    rng = np.random.default_rng(1)

    def as_tensor(a):
        return torch.as_tensor(a, dtype=torch.float32)

    batch = TrajectoryBatch(
        as_tensor(rng.normal(size=(2, 20, 2))),
        as_tensor(rng.normal(size=(2, 20, 1))),
        as_tensor(rng.normal(size=(2, 20))),
        as_tensor(rng.normal(size=(2, 20, 1))),
        torch.full((2,), 20),
    )
    starts = torch.zeros(2, 20, dtype=torch.bool)
    starts[:, [0, 9]] = True
    terms = segment_elbo(vae, batch, starts, generator=torch.Generator().manual_seed(2))
    terms["loss"].backward()
    assert all(bool(torch.isfinite(value)) for value in terms.values())
    assert all(bool(torch.isfinite(p.grad).all()) for p in vae.parameters() if p.grad is not None)


@pytest.mark.parametrize("top_k", [None, 4])
def test_a_row_that_no_candidate_explains_restarts_instead_of_nan(top_k):
    segment_filter = SegmentLengthFilter(2, 0.1, max_segment_length=6, top_k=top_k, dtype=torch.float64)
    width = segment_filter.capacity + 1
    for _ in range(3):
        segment_filter.step(torch.zeros(2, width, dtype=torch.float64))
    before = segment_filter.dense_posterior(6)[1].clone()
    impossible = torch.zeros(2, width, dtype=torch.float64)
    impossible[0] = -torch.inf
    segment_filter.step(impossible)
    posterior = segment_filter.dense_posterior(6)
    torch.testing.assert_close(posterior[0], torch.tensor([1.0, 0, 0, 0, 0, 0], dtype=torch.float64))
    assert float(segment_filter.log_evidence[0]) == -np.inf
    # the other env went on as usual: one more step of growth under a flat likelihood
    assert bool(torch.isfinite(posterior[1]).all()) and float(posterior[1].sum()) == pytest.approx(1.0)
    assert not torch.equal(posterior[1], before)
    segment_filter.step(torch.zeros(2, width, dtype=torch.float64))
    assert bool(torch.isfinite(segment_filter.log_posterior.exp()).all())
    assert segment_filter.map_length()[0] in (1, 2)


@pytest.mark.parametrize("cap, top_k", [(None, 8), (12, None), (12, 8)])
def test_width_is_bounded_by_the_episode_not_the_run(cap, top_k):
    """The dense width (and the hazard table) follows the longest episode in progress, not the
    number of steps ever taken: 20 episodes of 30 steps, by `reset` and by `episode_start`."""
    segment_filter = SegmentLengthFilter(3, 0.05, max_segment_length=cap, top_k=top_k)
    for step in range(600):
        episode_start = torch.tensor([step % 30 == 0, step % 30 == 0, False])
        if step % 30 == 15:
            segment_filter.reset(torch.tensor([False, False, True]))
        segment_filter.step(torch.zeros(3, segment_filter.capacity + 1), episode_start)
        assert segment_filter.longest_possible <= min(30, cap or 30)
        assert int(segment_filter.lengths.max()) <= segment_filter.longest_possible
    assert segment_filter.dense_posterior().shape[1] <= 30
    assert segment_filter._table_size <= 64


def observation(state, reward):
    return {"observation": np.asarray(state, np.float32), "previous_reward": np.asarray([reward], np.float32)}


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_predict_names_a_non_finite_input(bad):
    model = small_model(n_steps=32)
    with pytest.raises(ValueError, match=r"^observation\['observation'\]: expected finite values, got .* at index \(1,\)$"):
        model.predict(observation([0.0, bad], 0.0))
    with pytest.raises(ValueError, match=r"^observation\['previous_reward'\]: expected finite values"):
        model.predict(observation([0.0, 1.0], bad))


def test_predict_accepts_finite_outliers():
    model = small_model(n_steps=32)
    action, state = model.predict(observation([0.0, 1e8], -1e8))
    action, state = model.predict(observation([1e8, 0.0], 1e8), state=state, episode_start=np.array([False]))
    assert model.action_space.contains(action)
    assert bool(torch.isfinite(state.estimator.filter.log_posterior.exp()).all())


class RewardAt(gym.Wrapper):
    """Replaces the reward of one step (the 5th) by ``value``."""

    def __init__(self, env, value, at_step=5):
        super().__init__(env)
        self.value, self.at_step, self.steps = value, at_step, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, (self.value if self.steps == self.at_step else reward), terminated, truncated, info


def env_with_reward(value):
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(
        "SeCBAD-GridWorld-v0",
        n_envs=2,
        seed=0,
        env_kwargs=dict(shape=(2, 3), max_episode_steps=20),
        wrapper_class=lambda e: envs.PreviousRewardObservation(RewardAt(e, value)),
    )


def test_a_non_finite_reward_in_a_rollout_raises_a_one_line_error():
    model = small_model(env=env_with_reward(float("nan")))
    with pytest.raises(
        ValueError, match=r"^rollout observation\['previous_reward'\].*: expected finite values, got nan at index \(0,\)$"
    ):
        model.learn(64)


def test_a_rollout_with_a_finite_outlier_trains():
    model = small_model(env=env_with_reward(1e8))
    model.learn(64)
    assert model.num_timesteps == 64
    assert any(np.isclose(episode.rewards, 1e8).any() for episode in model.vae_buffer.episodes)
    assert bool(torch.isfinite(model.env.estimator.filter.log_posterior.exp()).all())
