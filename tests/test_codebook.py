"""The codebook option: the trajectory posterior exact under the decoder on a set of latents."""

import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env
from test_belief_estimator import ACT, OBS, random_steps
from test_secbad_ppo import GRID, grid_env, rollout_actions, small_model

import envs
from sb3_secbad import SeCBADPPO
from sb3_secbad.belief import BeliefVAE, OnlineBeliefEstimator
from sb3_secbad.inference import categorical_length_posterior
from sb3_secbad.ppo.codebook import collect_codebook, settled_beliefs


def code_log_likelihood_rows(vae, steps, codebook, env):
    """``(T, K)`` log p(e_t | c_k) of one env's steps, one decoder call per step and latent (row of an
    episode start: zeros), and the step index where its last episode started."""
    rows, start = [], 0
    for t, (prev_obs, action, reward, obs, starts) in enumerate(steps):
        if starts[env]:
            rows, start = [], t
        row = [
            0.0
            if starts[env]
            else float(vae.transition_log_likelihood(prev_obs[env], action[env], reward[env], obs[env], code).detach())
            for code in codebook
        ]
        rows.append(row)
    return np.array(rows), start


@pytest.mark.parametrize("limits", [dict(max_segment_length=40), dict(max_segment_length=40, top_k=40)])
def test_codebook_posterior_equals_the_exact_filter_under_the_decoder(limits):
    """With a codebook, p(G_t | data) is the exact filter over (G_t, code) whose likelihood is the
    decoder at each code (``categorical_length_posterior``, tested against enumeration), per env,
    across a mid-batch episode start; the encoder's belief plays no part in it."""
    torch.manual_seed(3)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8)
    codebook = torch.randn(6, 2, generator=torch.Generator().manual_seed(4)) * 2
    steps = random_steps(30, 2, seed=5, reset_at=[(13, 1)])
    estimator = OnlineBeliefEstimator(vae, 2, 0.1, n_samples=3, codebook=codebook, **limits)
    generator = torch.Generator().manual_seed(6)
    for prev_obs, action, reward, obs, start in steps:
        estimator.step(prev_obs, action, reward, obs, start, generator=generator)
    for env in range(2):
        rows, start = code_log_likelihood_rows(vae, steps, codebook, env)
        exact = categorical_length_posterior(rows, 0.1, max_segment_length=40)[-1]
        np.testing.assert_allclose(estimator.dense_posterior(40)[env], exact, atol=1e-5)
    plain = OnlineBeliefEstimator(vae, 2, 0.1, n_samples=3, **limits)
    for prev_obs, action, reward, obs, start in steps:
        plain.step(prev_obs, action, reward, obs, start, generator=generator)
    assert not np.allclose(plain.dense_posterior(40), estimator.dense_posterior(40), atol=1e-3)


def test_codebook_restart_forgets_the_evidence_of_its_env_only():
    torch.manual_seed(7)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8)
    codebook = torch.randn(5, 2, generator=torch.Generator().manual_seed(8))
    steps = random_steps(20, 2, seed=9)
    batched = OnlineBeliefEstimator(vae, 2, 0.1, max_segment_length=20, top_k=6, codebook=codebook)
    fresh = OnlineBeliefEstimator(vae, 1, 0.1, max_segment_length=20, top_k=6, codebook=codebook)
    untouched = OnlineBeliefEstimator(vae, 1, 0.1, max_segment_length=20, top_k=6, codebook=codebook)
    for t, (prev_obs, action, reward, obs, start) in enumerate(steps):
        if t == 8:
            batched.restart(torch.tensor([True, False]))
            fresh.restart(torch.tensor([True]))
        batched.step(prev_obs, action, reward, obs, start)
        untouched.step(prev_obs[1:], action[1:], reward[1:], obs[1:], start[1:])
        if t >= 8:
            # after the restart env 0 is a new episode: the same as an estimator that never saw the old one
            fresh.step(prev_obs[:1], action[:1], reward[:1], obs[:1], start[:1])
            np.testing.assert_allclose(batched.dense_posterior(20)[0], fresh.dense_posterior(20)[0], atol=1e-6)
        np.testing.assert_allclose(batched.dense_posterior(20)[1], untouched.dense_posterior(20)[0], atol=1e-6)


def test_codebook_bad_input_and_sources_that_do_not_score():
    vae = BeliefVAE(OBS, ACT, context_dim=1, latent_dim=2, hidden_size=8)
    with pytest.raises(ValueError, match=r"codebook: expected a \(K, 2\) array of latents with K >= 1, got shape \(4, 3\)"):
        OnlineBeliefEstimator(vae, 1, 0.1, codebook=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="codebook: expected finite latents, got NaN or inf"):
        OnlineBeliefEstimator(vae, 1, 0.1, codebook=np.array([[0.0, np.nan]]))
    # a source that does not score transitions has nothing for a codebook to score
    context = OnlineBeliefEstimator(
        vae, 1, 0.1, segment_source="context", context_prior=(0.0, 1.0, 0.1), codebook=np.zeros((3, 2))
    )
    assert context.codebook_model is None
    with pytest.raises(ValueError, match=r"codebook: expected a \(K, 2\) array"):
        small_model(codebook=np.zeros((3, 5)))


def test_fit_codebook_collects_settled_beliefs_and_is_saved(tmp_path):
    """``fit_codebook`` draws the codebook from the beliefs ``predict`` holds at G*_t >= min_length
    (every one of them where there are fewer), ``predict`` then scores with it, and it is saved
    with the model."""
    model = small_model()
    model.learn(64)
    env = make_vec_env("SeCBAD-GridWorld-v0", n_envs=1, wrapper_class=envs.PreviousRewardObservation, env_kwargs=GRID)
    beliefs = settled_beliefs(model, env, seed=3000, n_episodes=2, min_length=3)
    assert beliefs.shape[1] == 2 and len(beliefs) > 10
    # the same episodes give the same beliefs; the draw keeps rows of them
    np.testing.assert_array_equal(settled_beliefs(model, env, seed=3000, n_episodes=2, min_length=3), beliefs)
    codebook = model.fit_codebook(env, size=10, n_episodes=2, min_length=3)
    assert codebook.shape == (10, 2)
    assert all((row == beliefs).all(axis=1).any() for row in codebook)
    assert len(collect_codebook(model, env, size=10**6, n_episodes=2, min_length=3)) == len(beliefs)
    _, state = rollout_actions(model, seed=5, n_steps=30)
    np.testing.assert_array_equal(state.estimator.codebook.numpy(), codebook)
    model.save(tmp_path / "model")
    loaded = SeCBADPPO.load(tmp_path / "model")
    np.testing.assert_array_equal(loaded.codebook, codebook)
    loaded_actions = rollout_actions(loaded, seed=5, n_steps=30)[0]
    np.testing.assert_array_equal(loaded_actions, rollout_actions(model, seed=5, n_steps=30)[0])
    with pytest.raises(ValueError, match="min_length: no step of the 1 episodes had G"):
        settled_beliefs(model, env, seed=3000, n_episodes=1, min_length=10**6)
    with pytest.raises(ValueError, match="size: expected an integer >= 1, got 0"):
        model.fit_codebook(env, size=0)


def test_codebook_callback_fits_the_codebook_when_training_ends(tmp_path):
    """The callback gives the model, at the end of ``learn``, the codebook that ``fit_codebook`` draws
    from the same episodes of the training env's spec; before then the model has none; bad input
    fails at construction or at the start of training, not after it."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    from sb3_secbad.ppo import CodebookCallback

    model = small_model()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    seen = []

    class BeforeEnd(CodebookCallback):
        def _on_step(self) -> bool:
            seen.append(self.model.codebook)
            return True

    model.learn(64, callback=BeforeEnd(size=10, seed=3000, n_episodes=2, min_length=3))
    assert seen and all(codebook is None for codebook in seen)
    env = make_vec_env("SeCBAD-GridWorld-v0", n_envs=1, wrapper_class=envs.PreviousRewardObservation, env_kwargs=GRID)
    expected = collect_codebook(model, env, size=10, seed=3000, n_episodes=2, min_length=3)
    np.testing.assert_array_equal(model.codebook, expected)
    np.testing.assert_array_equal(model.policy.estimator_kwargs["codebook"].numpy(), expected)
    assert "codebook/size" in open(tmp_path / "progress.csv").readline().strip().split(",")
    with pytest.raises(ValueError, match="size: expected an integer >= 1, got 0"):
        CodebookCallback(size=0)
    with pytest.raises(ValueError, match="CodebookCallback: a SeCBAD-family model has a codebook, got PPO"):
        PPO("MultiInputPolicy", grid_env(), n_steps=16, batch_size=16).learn(16, callback=CodebookCallback())
