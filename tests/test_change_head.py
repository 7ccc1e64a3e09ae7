"""The change head: the filter's per-slot hazards against enumeration, the estimator's split against a
direct computation and against Eq. 6 itself, the head's loss against a from-scratch recomputation,
and the option in SeCBADPPO."""

import itertools
import math

import numpy as np
import pytest
import torch
from test_belief_estimator import ACT, OBS, random_steps, reencode
from test_belief_training import synthetic_episodes
from test_secbad_ppo import grid_env, rollout_actions, small_model

from sb3_secbad import SeCBADPPO, VariBADPPO
from sb3_secbad.belief import BeliefVAE, OnlineBeliefEstimator, TrajectoryBatch, change_loss, encode_segment_states
from sb3_secbad.inference import SegmentLengthFilter


def enumerate_posterior(log_likelihood, log_change, log_grow):
    """p(G_T | data) by summing every segmentation of T steps (step 0 always starts one).

    :param log_likelihood: ``(T, T + 1)`` row t: column 0 scores a new segment at t, column k the
        growth of a segment of length k
    :param log_change: ``(T, T + 1)`` row t, column k: log weight of ending a segment of length k at t
    :param log_grow: the same for growing it
    """
    n_steps = log_likelihood.shape[0]
    total = np.zeros(n_steps + 1)
    for starts in itertools.product([False, True], repeat=n_steps - 1):
        length, log_weight = 1, log_likelihood[0, 0]
        for t, start in enumerate(starts, start=1):
            if start:
                log_weight += log_change[t, length] + log_likelihood[t, 0]
                length = 1
            else:
                log_weight += log_grow[t, length] + log_likelihood[t, length]
                length += 1
        total[length] += math.exp(log_weight)
    return total[1:] / total.sum()


def test_per_slot_hazards_equal_enumerating_every_segmentation():
    n_steps, cap = 7, 10
    rng = np.random.default_rng(0)
    log_likelihood = rng.normal(0, 2, (n_steps, n_steps + 1))
    # weights that depend on the step and the length and need not sum to one
    log_change = np.log(rng.uniform(0.05, 0.9, (n_steps, n_steps + 1)))
    log_grow = np.log(rng.uniform(0.05, 2.0, (n_steps, n_steps + 1)))
    filt = SegmentLengthFilter(1, 0.3, max_segment_length=cap, dtype=torch.float64)
    for t in range(n_steps):
        # slot j holds length j + 1; column j + 1 of the likelihood grows it
        columns = np.zeros(cap + 1)
        columns[: n_steps + 1] = log_likelihood[t]
        hazards = np.zeros((2, cap))
        hazards[0, :n_steps] = log_change[t, 1:]
        hazards[1, :n_steps] = log_grow[t, 1:]
        slot_hazards = tuple(torch.as_tensor(h)[None] for h in hazards)
        filt.step(torch.as_tensor(columns)[None], torch.tensor([t == 0]), slot_hazards)
    expected = enumerate_posterior(log_likelihood, log_change, log_grow)
    np.testing.assert_allclose(filt.as_numpy(n_steps)[0], expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("limits", [dict(max_segment_length=12), dict(top_k=4), dict(max_segment_length=6, top_k=4)])
def test_the_priors_own_slot_hazards_give_the_plain_step(limits):
    rng = np.random.default_rng(1)
    plain = SegmentLengthFilter(3, {"name": "clipped_normal", "mean": 5, "std": 2, "min_length": 2}, **limits)
    given = SegmentLengthFilter(3, {"name": "clipped_normal", "mean": 5, "std": 2, "min_length": 2}, **limits)
    for t in range(15):
        scores = torch.as_tensor(rng.normal(0, 1, (3, plain.capacity + 1)), dtype=torch.float32)
        start = torch.tensor([t == 0, t == 0 or t == 9, t == 0])
        hazards = tuple(h.expand(3, -1) for h in given.slot_log_hazards())
        torch.testing.assert_close(given.step(scores, start, hazards), plain.step(scores, start))
        torch.testing.assert_close(given.log_posterior, plain.log_posterior)
        torch.testing.assert_close(given.lengths, plain.lengths)


def test_slot_hazards_of_the_wrong_shape_are_refused():
    filt = SegmentLengthFilter(2, 0.1, max_segment_length=5)
    wrong = (torch.zeros(2, 4), torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"slot_log_hazards\[0\]: expected a tensor of shape \(2, 5\), got \(2, 4\)"):
        filt.step(torch.zeros(2, 6), None, wrong)


def head_vae(seed=0, surprise=False):
    torch.manual_seed(seed)
    vae = BeliefVAE(OBS, ACT, latent_dim=3, hidden_size=16, change_head=True, change_surprise=surprise)
    with torch.no_grad():  # a head that says something (its initial bias says 1/80 everywhere)
        vae.change_decoder.head[-1].bias.fill_(-1.0)
    return vae


@pytest.mark.parametrize("surprise, weight", [(False, 0.0), (True, 0.0), (False, 0.7)])
def test_estimator_splits_each_slot_by_the_head_and_keeps_eq6s_marginal(surprise, weight):
    """With ``change_likelihood_weight=beta`` the head's log-odds get beta (log L_new - log L_j)."""
    vae = head_vae(surprise=surprise)
    hazard, cap = 0.1, 20
    estimator = OnlineBeliefEstimator(vae, 3, hazard, max_segment_length=cap, n_samples=3, change_likelihood_weight=weight)
    generator = torch.Generator().manual_seed(2)
    steps = random_steps(9, 3, seed=1, reset_at=[(5, 1)])
    for t, (prev_obs, action, reward, obs, start) in enumerate(steps):
        log_posterior = estimator.filter.log_posterior.double()
        state = generator.get_state()
        scores = estimator.transition_log_predictive(prev_obs, action, reward, obs, generator).double()
        generator.set_state(state)
        logit = vae.change_logit(prev_obs, action, reward, obs, estimator.hidden, estimator.count).double()
        estimator.step(prev_obs, action, reward, obs, start, generator=generator)
        if t == 0:
            continue
        logit = logit + weight * (scores[:, :1] - scores[:, 1:])
        log_q, log_not_q = torch.nn.functional.logsigmoid(logit), torch.nn.functional.logsigmoid(-logit)
        # M_j = H L_new + (1 - H) L_j, with the constant hazard written out
        log_marginal = torch.logaddexp(math.log(hazard) + scores[:, :1], math.log(1 - hazard) + scores[:, 1:])
        new = torch.logsumexp(log_posterior + log_marginal + log_q, dim=1, keepdim=True)
        grown = log_posterior + log_marginal + log_not_q
        expected = torch.cat([new, grown[:, :-1]], dim=1)
        expected = expected - torch.logsumexp(expected, dim=1, keepdim=True)
        for env in range(3):
            if start[env]:
                continue
            live = torch.isfinite(expected[env])
            torch.testing.assert_close(
                estimator.filter.log_posterior[env, live].double(), expected[env, live], atol=1e-4, rtol=0
            )


def test_a_head_that_repeats_eq6s_change_probability_gives_the_plain_filter(monkeypatch):
    vae = head_vae()
    hazard = 0.2
    with_head = OnlineBeliefEstimator(vae, 3, hazard, top_k=6, n_samples=3)
    plain = OnlineBeliefEstimator(vae, 3, hazard, top_k=6, n_samples=3, change_evidence=False)
    assert with_head.change_evidence and not plain.change_evidence
    generators = [torch.Generator().manual_seed(4) for _ in range(2)]
    replay = torch.Generator()

    def eq6_change_logit(prev_obs, action, reward, obs, hidden, count):
        # Eq. 6's own odds of a change for each slot, from the draws this step makes
        scores = with_head.transition_log_predictive(prev_obs, action, reward, obs, replay)
        return (math.log(hazard) + scores[:, :1]) - (math.log(1 - hazard) + scores[:, 1:])

    monkeypatch.setattr(vae, "change_logit", eq6_change_logit)
    for prev_obs, action, reward, obs, start in random_steps(25, 3, seed=3, reset_at=[(11, 2)]):
        replay.set_state(generators[0].get_state())
        with_head.step(prev_obs, action, reward, obs, start, generator=generators[0])
        plain.step(prev_obs, action, reward, obs, start, generator=generators[1])
        torch.testing.assert_close(with_head.filter.lengths, plain.filter.lengths)
        torch.testing.assert_close(with_head.filter.log_posterior, plain.filter.log_posterior, atol=1e-4, rtol=0)


def test_a_head_of_the_prior_odds_with_the_full_likelihood_ratio_gives_the_plain_filter(monkeypatch):
    """``change_likelihood_weight=1`` with a head that says the prior's log-odds, log H / (1 - H):
    the product of the two is Eq. 6's own change probability, so the plain filter's posterior."""
    vae = head_vae()
    hazard = 0.2
    product = OnlineBeliefEstimator(vae, 3, hazard, top_k=6, n_samples=3, change_likelihood_weight=1.0)
    plain = OnlineBeliefEstimator(vae, 3, hazard, top_k=6, n_samples=3, change_evidence=False)
    monkeypatch.setattr(
        vae, "change_logit", lambda *inputs: torch.full((3, product.filter.capacity), math.log(hazard / (1 - hazard)))
    )
    generators = [torch.Generator().manual_seed(6) for _ in range(2)]
    for prev_obs, action, reward, obs, start in random_steps(25, 3, seed=4, reset_at=[(9, 0)]):
        product.step(prev_obs, action, reward, obs, start, generator=generators[0])
        plain.step(prev_obs, action, reward, obs, start, generator=generators[1])
        torch.testing.assert_close(product.filter.lengths, plain.filter.lengths)
        torch.testing.assert_close(product.filter.log_posterior, plain.filter.log_posterior, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="change_likelihood_weight: expected a finite number >= 0, got -0.5"):
        OnlineBeliefEstimator(vae, 3, hazard, top_k=6, change_likelihood_weight=-0.5)


def random_batch(seed=5, n_steps=11, lengths=(11, 8)):
    """Episodes of random transitions, padded to ``n_steps`` rows."""
    generator = torch.Generator().manual_seed(seed)
    n_episodes = len(lengths)
    return TrajectoryBatch(
        obs=torch.randn(n_episodes, n_steps, OBS, generator=generator),
        actions=torch.randn(n_episodes, n_steps, ACT, generator=generator),
        rewards=torch.randn(n_episodes, n_steps, generator=generator),
        contexts=None,
        episode_length=torch.tensor(lengths),
    )


@pytest.mark.parametrize("reset_encoder,surprise", [(True, False), (False, False), (True, True)])
@torch.no_grad()
def test_change_loss_equals_a_recomputation_from_scratch(reset_encoder, surprise):
    """From the encoder state of the true segment that holds row t - 1 or, without the reset
    (DynaMITE-RL's session-termination prediction), of the whole episode so far."""
    vae = head_vae(seed=3, surprise=surprise)
    batch = random_batch()
    n_episodes, n_steps = batch.rewards.shape
    starts = torch.zeros(n_episodes, n_steps, dtype=torch.bool)
    starts[:, 0] = True
    starts[0, [1, 4, 9]] = True
    starts[1, [3, 7, 9]] = True  # row 9 lies past the second episode's end
    terms = change_loss(vae, batch, starts, reset_encoder=reset_encoder)

    losses, labels = [], []
    for episode in range(n_episodes):
        begin = 0
        for t in range(1, int(batch.episode_length[episode])):
            # the segment that holds row t - 1: its transitions arrive at rows max(begin, 1) .. t - 1
            transitions = [
                (batch.obs[episode, i], batch.actions[episode, i - 1], batch.rewards[episode, i - 1])
                for i in range(max(begin, 1), t)
            ]
            hidden = reencode(vae, transitions) if transitions else vae.initial_hidden(1)[0]
            logit = vae.change_logit(
                batch.obs[episode, t - 1],
                batch.actions[episode, t - 1],
                batch.rewards[episode, t - 1],
                batch.obs[episode, t],
                hidden,
                torch.tensor(float(len(transitions))),
            )
            label = float(starts[episode, t])
            probability = 1.0 / (1.0 + math.exp(-float(logit)))
            losses.append(-(label * math.log(probability) + (1 - label) * math.log(1 - probability)))
            labels.append(label)
            if starts[episode, t] and reset_encoder:
                begin = t
    assert float(terms["loss"]) == pytest.approx(np.mean(losses), rel=1e-5)
    # the two encoder states differ: so do the losses
    other = change_loss(vae, batch, starts, reset_encoder=not reset_encoder)
    assert float(other["loss"]) != pytest.approx(float(terms["loss"]), rel=1e-4)
    assert float(terms["rate"]) == pytest.approx(np.mean(labels))


def test_the_head_learns_where_segments_start():
    torch.manual_seed(6)
    vae = BeliefVAE(2, 1, context_dim=1, latent_dim=2, hidden_size=32, decoder_sizes=(32, 16), change_head=True)
    batch, starts, _ = synthetic_episodes(32, 60, seed=7)
    optimizer = torch.optim.Adam(vae.parameters(), lr=3e-3)
    before = change_loss(vae, batch, starts)["loss"].item()
    for _ in range(150):
        loss = change_loss(vae, batch, starts)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    held_out, held_starts, _ = synthetic_episodes(16, 60, seed=8)
    after = change_loss(
        vae, TrajectoryBatch(held_out.obs, held_out.actions, held_out.rewards, None, held_out.episode_length), held_starts
    )
    assert after["loss"].item() < 0.5 * before
    # on held-out episodes the head's probability at the true starts is far above elsewhere
    with torch.no_grad():
        hidden, count = encode_segment_states(vae, held_out, held_starts)
        logit = vae.change_logit(
            held_out.obs[:, :-1],
            held_out.actions[:, :-1],
            held_out.rewards[:, :-1],
            held_out.obs[:, 1:],
            hidden[:, :-1],
            count[:, :-1],
        )
    probability, label = torch.sigmoid(logit), held_starts[:, 1:]
    assert float(probability[label].mean()) > 0.5
    assert float(probability[~label].mean()) < 0.05


def test_change_logit_without_a_head_is_a_clear_error():
    vae = BeliefVAE(OBS, ACT, latent_dim=3, hidden_size=16)
    assert vae.change_decoder is None
    with pytest.raises(ValueError, match="change_logit: this model has no change decoder"):
        vae.change_logit(
            torch.zeros(OBS), torch.zeros(ACT), torch.zeros(()), torch.zeros(OBS), torch.zeros(16), torch.zeros(())
        )


def test_the_surprise_input_is_the_decoders_log_ratio_at_the_belief_mean():
    """With ``change_surprise`` the head reads asinh(log p(e | mean) - log p(e | 0)) beside the
    encoder state, recomputed here from the reward decoder's Gaussian; 0 for an empty segment;
    no gradient reaches the decoders through it."""
    vae = head_vae(seed=4, surprise=True)
    generator = torch.Generator().manual_seed(0)
    prev_obs, obs = torch.randn(2, OBS, generator=generator), torch.randn(2, OBS, generator=generator)
    action, reward = torch.randn(2, ACT, generator=generator), torch.randn(2, generator=generator)
    hidden, count = torch.randn(2, 3, 16, generator=generator), torch.tensor([[0.0, 2.0, 5.0], [1.0, 3.0, 0.0]])
    logit = vae.change_logit(prev_obs, action, reward, obs, hidden, count)

    def reward_log_density(latent):  # unit noise: log N(r; mu(s, a, s', c), 1)
        inputs = torch.cat([prev_obs, action, obs], dim=-1).unsqueeze(1).expand(-1, 3, -1)
        predicted = vae.reward_decoder.head(
            torch.relu(vae.reward_decoder.input_layer(inputs) + vae.reward_decoder.latent_layer(latent))
        )[..., 0]
        return -0.5 * (reward.unsqueeze(1) - predicted) ** 2 - 0.5 * math.log(2 * math.pi)

    mean = torch.where(count.unsqueeze(-1) > 0, vae.mean_head(hidden), 0.0)
    surprise = torch.asinh(reward_log_density(mean) - reward_log_density(torch.zeros_like(mean)))
    assert torch.all(surprise[count == 0] == 0.0) and torch.all(surprise[count > 0] != 0.0)
    state = torch.cat([hidden, torch.log1p(count).unsqueeze(-1), surprise.unsqueeze(-1)], dim=-1)
    direct = vae.change_decoder(torch.cat([prev_obs, action, reward.unsqueeze(-1), obs], dim=-1), state)[..., 0]
    torch.testing.assert_close(logit, direct, atol=1e-5, rtol=1e-5)
    logit.sum().backward()
    assert all(p.grad is None for p in vae.reward_decoder.parameters())
    assert all(p.grad is not None for p in vae.change_decoder.parameters())
    # the head has one input more than without the option
    plain = head_vae(seed=4)
    assert plain.change_decoder.latent_layer.in_features == vae.change_decoder.latent_layer.in_features - 1


def test_secbad_ppo_trains_the_head_and_predict_uses_it(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20), change_head=True, vae_updates=2)
    head = model.policy.vae.change_decoder
    before = [p.detach().clone() for p in head.parameters()]
    model.learn(128)
    assert any(not torch.equal(a, b.detach()) for a, b in zip(before, head.parameters()))
    logged = model.logger.name_to_value
    assert {"vae/change_loss", "vae/change_rate", "vae/change_predicted_rate"} <= set(logged)
    assert model.policy.make_estimator(1).change_evidence
    actions = rollout_actions(model, seed=5)[0]
    model.save(tmp_path / "head")
    loaded = SeCBADPPO.load(tmp_path / "head")
    assert loaded.change_head and loaded.policy.vae.change_decoder is not None
    np.testing.assert_array_equal(rollout_actions(loaded, seed=5)[0], actions)
    # Eq. 6 alone on the same model, for comparing the two
    plain = SeCBADPPO.load(tmp_path / "head", change_evidence=False)
    assert not plain.policy.make_estimator(1).change_evidence
    # the head's odds times Eq. 6's likelihood ratio, a test-time setting of the same model
    assert loaded.policy.make_estimator(1).change_likelihood_weight == 0.0
    product = SeCBADPPO.load(tmp_path / "head", change_likelihood_weight=0.5)
    assert product.policy.make_estimator(1).change_likelihood_weight == 0.5
    with pytest.raises(ValueError, match="change_likelihood_weight: expected a finite number >= 0"):
        SeCBADPPO.load(tmp_path / "head", change_likelihood_weight=-1.0).policy.make_estimator(1)


def test_secbad_ppo_with_the_surprise_input_trains_saves_and_loads(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20), change_head=True, change_surprise=True, vae_updates=2)
    assert model.policy.vae.change_surprise
    model.learn(128)
    actions = rollout_actions(model, seed=5)[0]
    model.save(tmp_path / "surprise")
    loaded = SeCBADPPO.load(tmp_path / "surprise")
    assert loaded.change_surprise and loaded.policy.vae.change_surprise
    np.testing.assert_array_equal(rollout_actions(loaded, seed=5)[0], actions)


def test_models_without_a_head_never_use_one():
    model = small_model(env=grid_env(max_episode_steps=20))
    assert model.policy.vae.change_decoder is None
    assert not model.policy.make_estimator(1).change_evidence
    model.learn(64)
    assert "vae/change_loss" not in model.logger.name_to_value


def test_change_head_arguments():
    with pytest.raises(ValueError, match="change_head: a one-segment-per-episode belief"):
        small_model(VariBADPPO, change_head=True)
    with pytest.raises(ValueError, match="change_surprise: the surprise is an input of the change head; it needs change_head"):
        small_model(change_surprise=True)
    with pytest.raises(ValueError, match="change_weight"):
        small_model(change_head=True, change_weight=-1.0)


def test_head_only_steps_move_the_head_and_nothing_else():
    model = small_model(env=grid_env(max_episode_steps=20), change_head=True, vae_updates=0, change_updates=3)
    model.learn(64)
    vae = model.policy.vae
    before = {name: p.detach().clone() for name, p in vae.named_parameters()}
    terms = model.train_vae()
    assert "change_head_loss" in terms and terms["change_head_loss"] > 0
    for name, p in vae.named_parameters():
        moved = not torch.equal(before[name], p.detach())
        assert moved == name.startswith("change_decoder."), name


def test_change_loss_without_encoder_gradient_is_the_same_loss():
    batch, starts, _ = synthetic_episodes(3, 30, seed=2)
    torch.manual_seed(4)
    vae = BeliefVAE(2, 1, context_dim=1, latent_dim=2, hidden_size=8, change_head=True)
    joint = change_loss(vae, batch, starts)["loss"]
    head_only = change_loss(vae, batch, starts, train_encoder=False)["loss"]
    assert float(joint) == pytest.approx(float(head_only))
    head_only.backward()
    assert all(p.grad is None for p in vae.gru.parameters())
    assert all(p.grad is not None for p in vae.change_decoder.parameters())


def test_change_updates_need_a_head():
    with pytest.raises(ValueError, match="change_updates: training a change head needs change_head=True"):
        small_model(change_updates=2)
    with pytest.raises(ValueError, match="change_updates: expected an integer >= 0, got -1"):
        small_model(change_head=True, change_updates=-1)


def test_fit_change_head_adds_and_trains_a_head_and_nothing_else(tmp_path):
    model = small_model(env=grid_env(max_episode_steps=20))
    model.learn(64)
    steps = model.num_timesteps
    # parameters and buffers (the policy's input normalisers, which rollouts update)
    before = {name: value.detach().clone() for name, value in model.policy.state_dict().items()}
    terms = model.fit_change_head(total_timesteps=128, n_updates=5)
    assert terms["change_head_loss"] > 0
    assert model.change_head and model.policy.vae.change_decoder is not None
    assert model.num_timesteps == steps
    after = model.policy.state_dict()
    assert set(after) - set(before) == {name for name in after if name.startswith("vae.change_decoder.")}
    for name, value in before.items():
        assert torch.equal(value, after[name]), name  # policy, normalisers, encoder and decoders untouched
    assert model.policy.make_estimator(1).change_evidence
    actions = rollout_actions(model, seed=3)[0]
    model.save(tmp_path / "fitted")
    # the freeze ends with the fit: a later training's rollouts update the normalisers again
    frozen = {name: value.clone() for name, value in model.policy.belief_normalizer.state_dict().items()}
    model.learn(32, reset_num_timesteps=False)
    moved = model.policy.belief_normalizer.state_dict()
    assert any(not torch.equal(frozen[name], moved[name]) for name in frozen)
    loaded = SeCBADPPO.load(tmp_path / "fitted")
    np.testing.assert_array_equal(rollout_actions(loaded, seed=3)[0], actions)
    with pytest.raises(ValueError, match="n_updates: expected an integer >= 1, got 0"):
        model.fit_change_head(64, 0)
