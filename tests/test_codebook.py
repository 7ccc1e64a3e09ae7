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


@pytest.mark.parametrize("noise", ["unit", "learned", "heteroscedastic", "student_t", "heteroscedastic_student_t"])
def test_noise_scale_multiplies_each_rows_std(noise):
    """``noise_scale`` (one factor per leading row) gives the log density of each decoder's own
    distribution (torch's ``Normal`` / ``StudentT``) with its std (Student-t: scale) times that
    factor, for every noise model, summed over the reward and the state decoders."""
    torch.manual_seed(11)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8, decoder_noise=noise, decode_state=True)
    with torch.no_grad():
        for parameter in vae.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))  # learned stds away from 1
    prev_obs, action, reward, obs, _ = random_steps(1, 3, seed=12)[0]
    latent = torch.randn(3, 4, 2)
    scale = torch.tensor([0.5, 1.0, 2.5])
    factor = scale.reshape(3, 1, 1)

    def expected_log_density(name, inputs, target):
        mean, log_std, dof = vae._noise(name, getattr(vae, f"{name}_decoder")(inputs, latent))  # unscaled
        std = (torch.ones_like(mean) if log_std is None else torch.exp(log_std).expand_as(mean)) * factor
        dist = torch.distributions.Normal(mean, std) if dof is None else torch.distributions.StudentT(dof, mean, std)
        return dist.log_prob(target.unsqueeze(1)).sum(-1)

    with torch.no_grad():
        expected = expected_log_density("reward", torch.cat([prev_obs, action, obs], -1), reward.unsqueeze(-1))
        expected += expected_log_density("state", torch.cat([prev_obs, action], -1), obs)
        scaled = vae.transition_log_likelihood(prev_obs, action, reward, obs, latent, noise_scale=scale)
        unscaled = vae.transition_log_likelihood(prev_obs, action, reward, obs, latent)
    np.testing.assert_allclose(scaled, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(scaled[1], unscaled[1], rtol=1e-6)
    assert not np.allclose(scaled[0], unscaled[0], atol=1e-3)


def test_per_env_noise_scales_equal_one_estimator_per_scale():
    """A codebook estimator whose envs have different noise scales gives each env the posterior of
    an estimator run with that scale alone; a scale of 1 is the noise as trained; a scale <= 0 or a
    wrong shape is refused by name."""
    torch.manual_seed(13)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8, decoder_noise="learned")
    codebook = torch.randn(5, 2, generator=torch.Generator().manual_seed(14))
    steps = random_steps(25, 1, seed=15)
    scales = np.array([0.3, 1.0, 1.7])
    batched = OnlineBeliefEstimator(vae, 3, 0.1, max_segment_length=30, codebook=codebook, noise_scale=scales)
    singles = [OnlineBeliefEstimator(vae, 1, 0.1, max_segment_length=30, codebook=codebook, noise_scale=s) for s in scales]
    default = OnlineBeliefEstimator(vae, 1, 0.1, max_segment_length=30, codebook=codebook)
    assert default.noise_scale is None and singles[1].noise_scale is None
    for prev_obs, action, reward, obs, start in steps:
        batched.step(*(value.expand(3, *value.shape[1:]) for value in (prev_obs, action, reward, obs, start)))
        for single in singles + [default]:
            single.step(prev_obs, action, reward, obs, start)
    for row, single in enumerate(singles):
        np.testing.assert_allclose(batched.dense_posterior(30)[row], single.dense_posterior(30)[0], atol=1e-5)
    np.testing.assert_allclose(singles[1].dense_posterior(30), default.dense_posterior(30), atol=1e-6)
    assert not np.allclose(singles[0].dense_posterior(30), singles[2].dense_posterior(30), atol=1e-3)
    with pytest.raises(ValueError, match=r"noise_scale: expected values > 0, got 0"):
        OnlineBeliefEstimator(vae, 1, 0.1, noise_scale=0.0)
    with pytest.raises(ValueError, match=r"noise_scale: expected a float or an array of shape \(2,\)"):
        OnlineBeliefEstimator(vae, 2, 0.1, noise_scale=[1.0, 2.0, 3.0])


def test_noise_scale_reaches_eq6_draws():
    """Without a codebook, Eq. 6's score of each candidate is ``log mean_k N(r; m(c_k), s sigma)``
    over the same draws ``c_k`` from its belief, with each env's own scale ``s``."""
    torch.manual_seed(16)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8, decoder_noise="learned")
    scales = np.array([0.4, 2.0])
    estimator = OnlineBeliefEstimator(vae, 2, 0.1, max_segment_length=30, n_samples=3, noise_scale=scales)
    steps = random_steps(6, 2, seed=17)
    for prev_obs, action, reward, obs, start in steps[:-1]:
        estimator.step(prev_obs, action, reward, obs, start, generator=torch.Generator().manual_seed(0))
    prev_obs, action, reward, obs, _ = steps[-1]
    scores = estimator.transition_log_predictive(prev_obs, action, reward, obs, torch.Generator().manual_seed(18))
    with torch.no_grad():
        hidden, count = estimator._candidates()
        mean, logvar = vae.latent_params(hidden, count)
        noise = torch.randn(2, 1, 3, 2, generator=torch.Generator().manual_seed(18))
        latent = mean.unsqueeze(2) + torch.exp(0.5 * logvar).unsqueeze(2) * noise
        dist = vae.reward_distribution(prev_obs, action, obs, latent)
        factor = torch.as_tensor(scales, dtype=torch.float32).reshape(2, 1, 1)
        density = torch.distributions.Normal(dist.loc, dist.scale * factor).log_prob(reward.reshape(2, 1, 1)).exp()
    np.testing.assert_allclose(scores, torch.log(density.mean(-1)), rtol=1e-5, atol=1e-5)


def test_trajectory_log_evidence_equals_enumerated_segmentations():
    """The evidence of recorded transitions under the codebook posterior is ``log sum over every
    segmentation of prior x prod over segments of mean_k prod_t p(e_t | c_k)``, enumerated, for each
    noise scale (constant hazard h: a step starts a segment with probability h)."""
    from sb3_secbad.ppo.codebook import EpisodeInputs, trajectory_log_evidence

    hazard = 0.2
    model = small_model(trajectory_hazard=hazard, decoder_noise="learned", top_k=None, max_segment_length=50)
    vae = model.policy.vae
    codebook = torch.randn(4, 2, generator=torch.Generator().manual_seed(19))
    model.policy.estimator_kwargs["codebook"] = codebook
    generator = torch.Generator().manual_seed(20)
    length = 6  # step 0 starts the episode; transitions at steps 1-5
    obs = torch.randn(length + 1, vae.obs_dim, generator=generator)
    episode = EpisodeInputs(
        prev_obs=torch.cat([torch.zeros(1, vae.obs_dim), obs[:-2]]),
        action=torch.randn(length, vae.action_dim, generator=generator),
        reward=torch.randn(length, generator=generator) * 2,
        obs=obs[:-1],
    )
    scales = [0.5, 1.0, 2.0]
    evidence = trajectory_log_evidence(model, [episode, episode], scales)
    import itertools

    for index, scale in enumerate(scales):
        with torch.no_grad():
            rows = np.stack(
                [
                    vae.transition_log_likelihood(
                        episode.prev_obs[t : t + 1],
                        episode.action[t : t + 1],
                        episode.reward[t : t + 1],
                        episode.obs[t : t + 1],
                        codebook.unsqueeze(0),
                        torch.tensor([scale]),
                    )[0].numpy()
                    for t in range(1, length)
                ]
            ).astype(np.float64)
        terms = []
        for changes in itertools.product([False, True], repeat=length - 1):
            log_prior = sum(np.log(hazard) if change else np.log(1 - hazard) for change in changes)
            groups, current = [], []
            for t, change in enumerate(changes):
                if change and current:
                    groups.append(current)
                    current = []
                current.append(t)
            groups.append(current)
            log_segments = sum(np.log(np.mean(np.exp(rows[group].sum(axis=0)))) for group in groups)
            terms.append(log_prior + log_segments)
        np.testing.assert_allclose(evidence[index], 2 * np.logaddexp.reduce(terms), rtol=1e-5)


def test_fit_codebook_with_noise_scales_keeps_the_scale_of_highest_evidence(tmp_path):
    """``fit_codebook(noise_scales=...)`` sets ``noise_scale`` to the scale whose evidence on the
    codebook episodes is highest, ``predict`` scores with it, and it is saved with the model; the
    callback does the same and logs it."""
    from stable_baselines3.common.logger import configure

    from sb3_secbad.ppo import CodebookCallback
    from sb3_secbad.ppo.codebook import NOISE_SCALES, collect_codebook_and_episodes, trajectory_log_evidence

    model = small_model(decoder_noise="learned")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(64, callback=CodebookCallback(size=10, seed=3000, n_episodes=2, min_length=3, fit_noise_scale=True))
    env = make_vec_env("SeCBAD-GridWorld-v0", n_envs=1, wrapper_class=envs.PreviousRewardObservation, env_kwargs=GRID)
    _, inputs = collect_codebook_and_episodes(model, env, size=10, seed=3000, n_episodes=2, min_length=3)
    evidence = trajectory_log_evidence(model, inputs, NOISE_SCALES)
    assert model.noise_scale == NOISE_SCALES[int(np.argmax(evidence))]
    np.testing.assert_allclose(list(model.noise_scale_evidence.values()), evidence)
    assert model.policy.estimator_kwargs["noise_scale"] == model.noise_scale
    assert "codebook/noise_scale" in open(tmp_path / "progress.csv").readline().strip().split(",")
    _, state = rollout_actions(model, seed=5, n_steps=10)
    expected = None if model.noise_scale == 1.0 else [model.noise_scale]
    assert (state.estimator.noise_scale is None) == (expected is None)
    model.save(tmp_path / "model")
    loaded = SeCBADPPO.load(tmp_path / "model")
    assert loaded.noise_scale == model.noise_scale
    assert SeCBADPPO.load(tmp_path / "model", noise_scale=0.25).policy.make_estimator(1).noise_scale.item() == 0.25
    with pytest.raises(ValueError, match="noise_scale: expected a finite number > 0, got -1"):
        small_model(noise_scale=-1.0)


@pytest.mark.parametrize("limits", [dict(max_segment_length=40), dict(max_segment_length=40, top_k=20)])
def test_hold_margin_reads_the_held_map_online(limits):
    """With ``hold_margin``, the estimator's G*_t at every step is ``held_map_length`` of its own
    posteriors so far (the offline rule), per env across a mid-batch episode start and a restart;
    the ``"map"`` belief is that slot's; margin 0 is the plain MAP."""
    from sb3_secbad.inference import held_map_length

    torch.manual_seed(21)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8, decoder_noise="learned")
    steps = random_steps(40, 2, seed=22, reset_at=[(17, 1)])
    held = OnlineBeliefEstimator(vae, 2, 0.1, hold_margin=1.5, **limits)
    plain = OnlineBeliefEstimator(vae, 2, 0.1, **limits)
    posteriors, readings, plain_readings = [], [], []
    for t, (prev_obs, action, reward, obs, start) in enumerate(steps):
        if t == 30:
            held.restart(torch.tensor([True, False]))
            plain.restart(torch.tensor([True, False]))
            posteriors.append(held.dense_posterior(40))
            readings.append(held.map_length().numpy())
            plain_readings.append(plain.map_length().numpy())
        generator = torch.Generator().manual_seed(t)
        held.step(prev_obs, action, reward, obs, start, generator=generator)
        plain.step(prev_obs, action, reward, obs, start, generator=torch.Generator().manual_seed(t))
        posteriors.append(held.dense_posterior(40))
        readings.append(held.map_length().numpy())
        plain_readings.append(plain.map_length().numpy())
        np.testing.assert_allclose(held.dense_posterior(40), plain.dense_posterior(40), atol=1e-6)
    posteriors, readings = np.stack(posteriors), np.stack(readings)
    for env, episode_starts in ((0, [0, 30]), (1, [0, 17])):
        bounds = episode_starts + [len(posteriors)]
        for first, end in zip(bounds[:-1], bounds[1:]):
            expected = held_map_length(posteriors[first:end, env], 1.5)
            np.testing.assert_array_equal(readings[first:end, env], expected)
    assert (readings != np.stack(plain_readings)).any()  # the rule held somewhere
    slot = held._held_slot
    mean = held.belief("map")[0]
    expected_mean = vae.latent_params(held.hidden, held.count)[0][torch.arange(2), slot]
    np.testing.assert_allclose(mean.detach(), expected_mean.detach(), atol=1e-6)
    with pytest.raises(ValueError, match="hold_margin: expected a finite number >= 0, got -1"):
        OnlineBeliefEstimator(vae, 1, 0.1, hold_margin=-1.0)


@pytest.mark.parametrize("limits", [dict(max_segment_length=40), dict(max_segment_length=40, top_k=20)])
@pytest.mark.parametrize("hold_margin", [0.0, 0.5])
def test_placement_margin_reads_the_offline_rule_online(limits, hold_margin):
    """With ``placement_margin`` the estimator's G*_t at every step is ``held_map_length`` of its own
    posteriors with the same margins, and the offline rule's switch is the longest length within
    the placement margin of the most probable (a from-scratch loop over the posterior)."""
    from sb3_secbad.inference import held_map_length

    torch.manual_seed(23)
    vae = BeliefVAE(OBS, ACT, latent_dim=2, hidden_size=8, decoder_noise="learned")
    steps = random_steps(40, 2, seed=24, reset_at=[(17, 1)])
    placed = OnlineBeliefEstimator(vae, 2, 0.1, hold_margin=hold_margin, placement_margin=2.0, **limits)
    posteriors, readings = [], []
    for t, (prev_obs, action, reward, obs, start) in enumerate(steps):
        placed.step(prev_obs, action, reward, obs, start, generator=torch.Generator().manual_seed(t))
        posteriors.append(placed.dense_posterior(40))
        readings.append(placed.map_length().numpy())
    posteriors, readings = np.stack(posteriors), np.stack(readings)
    moved = False
    for env, episode_starts in ((0, [0]), (1, [0, 17])):
        bounds = episode_starts + [len(posteriors)]
        for first, end in zip(bounds[:-1], bounds[1:]):
            episode = posteriors[first:end, env]
            expected = held_map_length(episode, hold_margin, placement_margin=2.0)
            np.testing.assert_array_equal(readings[first:end, env], expected)
            # from scratch: a step that does not hold takes the longest length within 2 nats of the best
            with np.errstate(divide="ignore"):
                log_posterior = np.log(episode)
            for t in range(len(episode)):
                top = log_posterior[t].max()
                held = expected[t - 1] + 1 if t > 0 else 0
                if t == 0 or held > episode.shape[1] or top - log_posterior[t, held - 1] > hold_margin:
                    longest = max(g for g in range(1, episode.shape[1] + 1) if log_posterior[t, g - 1] >= top - 2.0)
                    assert expected[t] == longest
            moved = moved or (expected != held_map_length(episode, hold_margin)).any()
    assert moved  # the placement moved some switch on this data (else the test would not test it)
    with pytest.raises(ValueError, match="placement_margin: expected a finite number >= 0, got -1"):
        OnlineBeliefEstimator(vae, 1, 0.1, placement_margin=-1.0)
    with pytest.raises(ValueError, match="placement_margin: expected a finite value >= 0"):
        held_map_length(posteriors[:, 0], 0.5, placement_margin=-1.0)


def test_hold_margin_reaches_predict_and_can_be_replaced_at_load(tmp_path):
    model = small_model(hold_margin=0.5)
    assert model.policy.make_estimator(1).hold_margin == 0.5
    model.save(tmp_path / "model")
    replaced = SeCBADPPO.load(tmp_path / "model", hold_margin=2.0)
    _, state = rollout_actions(replaced, seed=5, n_steps=5)
    assert state.estimator.hold_margin == 2.0
    with pytest.raises(ValueError, match="hold_margin: expected a finite number >= 0, got -0.5"):
        small_model(hold_margin=-0.5)
    placed = SeCBADPPO.load(tmp_path / "model", placement_margin=1.0)
    _, state = rollout_actions(placed, seed=5, n_steps=5)
    assert (state.estimator.hold_margin, state.estimator.placement_margin) == (0.5, 1.0)


def test_bench_belief_information_best_codebook_entry_against_a_loop(monkeypatch):
    """The benchmark's best codebook entry per true segment (least squared error on the training
    rows, scored on the test rows) equals a loop over segments and entries."""
    from test_cli import ROOT, benchmark_module

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # it imports a benchmark beside it

    information = benchmark_module("bench_belief_information")
    torch.manual_seed(0)
    vae = BeliefVAE(OBS, ACT, latent_dim=2)
    n = 40
    data = {
        "prev_obs": torch.randn(n, OBS),
        "action": torch.randn(n, ACT),
        "obs": torch.randn(n, OBS),
        "reward": torch.randn(n),
        "segment": torch.arange(n) // 10,
    }
    codebook = torch.randn(7, 2)
    train, test = torch.arange(n)[torch.arange(n) % 3 != 0], torch.arange(n)[torch.arange(n) % 3 == 0]
    with torch.no_grad():
        squared_errors = []
        for row in range(n):
            step = (data["prev_obs"][row], data["action"][row], data["obs"][row])
            means = [vae.reward_mean(*step, entry) for entry in codebook]
            squared_errors.append([(float(mean) - float(data["reward"][row])) ** 2 for mean in means])
    squared_errors = np.array(squared_errors)
    segment = data["segment"].numpy()
    test_errors = []
    for s in range(4):
        rows = [row for row in train.tolist() if segment[row] == s]
        best = int(np.argmin(squared_errors[rows].sum(axis=0)))
        test_errors += [squared_errors[row, best] for row in test.tolist() if segment[row] == s]
    predicted, best = information.best_codebook_entries(vae, codebook, data, train, chunk=3)
    own = predicted[torch.arange(n), best[data["segment"]]]
    got = information.best_codebook_entry_rms(own, data, test)
    assert got == pytest.approx(float(np.sqrt(np.mean(test_errors))), rel=1e-5)


def test_bench_belief_information_contrast_counts_the_first_steps_after_effective_changes(monkeypatch):
    """The contrast table pools the first steps of segments after an effective change (none of a
    first segment, none after a change below the threshold), per size quartile, against a direct
    computation of the predicted change and the evidence numerator."""
    from test_cli import ROOT, benchmark_module

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    information = benchmark_module("bench_belief_information")
    rng = np.random.default_rng(0)
    # 6 segments of 8 steps; segment 0 has no segment before it, segment 3 follows a change of 0.1
    sizes = [np.nan, 1.0, 2.0, 0.1, 3.0, 4.0]
    step = np.tile(np.arange(8), 6)
    before = np.repeat(np.array([[np.nan]] + [[0.0]] * 5), 8, axis=0)
    latent = np.repeat(np.array([[0.0]] + [[s] for s in sizes[1:]]), 8, axis=0)
    columns = {"reward": rng.normal(size=48), "exact_mean": rng.normal(size=48), "exact_mean_previous": rng.normal(size=48)}
    data = {key: torch.as_tensor(value, dtype=torch.float32) for key, value in columns.items()}
    data.update(segment_step=torch.as_tensor(step), latent=torch.as_tensor(latent), previous_latent=torch.as_tensor(before))
    own, previous = rng.normal(size=48), rng.normal(size=48)
    quartiles = information.contrast_by_change_size(own, previous, data, {"threshold": 0.25, "period": None}, first_steps=5)
    assert [entry["n_rows"] for entry in quartiles] == [5, 5, 5, 5]  # sizes 1, 2, 3, 4: one segment each
    reward = data["reward"].numpy().astype(np.float64)
    for entry, segment in zip(quartiles, (1, 2, 4, 5)):
        rows = np.arange(8 * segment, 8 * segment + 5)
        expected = np.sqrt(np.mean((own[rows] - previous[rows]) ** 2))
        assert entry["model_predicted_change_rms"] == pytest.approx(expected)
        gain = (reward[rows] - previous[rows]) ** 2 - (reward[rows] - own[rows]) ** 2
        assert entry["model_evidence_numerator"] == pytest.approx(np.mean(gain))
        exact = data["exact_mean"].numpy()[rows].astype(np.float64) - data["exact_mean_previous"].numpy()[rows]
        assert entry["exact_predicted_change_rms"] == pytest.approx(np.sqrt(np.mean(exact**2)), rel=1e-6)


def test_bench_belief_information_lag_one_autocorrelation(monkeypatch):
    """Within-segment lag-one autocorrelation: -1 for an alternating sign whatever each segment's
    offset, a pooled brute force for a trend, and no pair across a segment boundary."""
    from test_cli import ROOT, benchmark_module

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    information = benchmark_module("bench_belief_information")
    segment = np.repeat([0, 1], 6)
    alternating = np.tile([1.0, -1.0], 6) + np.repeat([5.0, -5.0], 6)
    assert information.lag_one_autocorrelation(alternating, segment) == pytest.approx(-1.0)
    trend = np.concatenate([np.arange(6.0), 10.0 * np.arange(6.0)])
    products, first, second = 0.0, 0.0, 0.0
    for s in (0, 1):
        x = trend[segment == s] - trend[segment == s].mean()
        products += (x[:-1] * x[1:]).sum()
        first, second = first + (x[:-1] ** 2).sum(), second + (x[1:] ** 2).sum()
    assert information.lag_one_autocorrelation(trend, segment) == pytest.approx(products / np.sqrt(first * second))
