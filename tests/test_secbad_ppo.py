"""SeCBADPPO and VariBADPPO in Stable-Baselines3: predict, save/load, buffers, errors."""

import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import envs
from sb3_secbad import ALGOS, FANSPPO, SeCBADPPO, VariBADPPO
from sb3_secbad.belief import episode_segmentation, segment_elbo
from sb3_secbad.ppo import BeliefVecEnv

GRID = dict(shape=(2, 3), segment_params={"mean": 20, "std": 4, "min_length": 8})


def grid_env(n_envs=2, seed=0, **kwargs):
    return make_vec_env(
        "SeCBAD-GridWorld-v0",
        n_envs=n_envs,
        seed=seed,
        wrapper_class=envs.PreviousRewardObservation,
        env_kwargs={**GRID, **kwargs},
    )


def small_model(algo=SeCBADPPO, env=None, **kwargs):
    options = dict(n_steps=32, batch_size=64, seed=0, latent_dim=2, top_k=8, vae_batch_size=4, n_elbo=8, n_decode=8)
    options.update(kwargs)
    return algo("SeCBADPolicy", env if env is not None else grid_env(), **options)


def rollout_actions(model, seed, n_steps=60, env_id="SeCBAD-GridWorld-v0", env_kwargs=GRID):
    env = envs.PreviousRewardObservation(gym.make(env_id, **env_kwargs))
    obs, _ = env.reset(seed=seed)
    state, start, actions = None, True, []
    for _ in range(n_steps):
        action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
        actions.append(np.asarray(action).copy())
        obs, _, terminated, truncated, _ = env.step(action)
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return np.array(actions), state


def trains_and_reloads(model, trained_parameters, tmp_path, name: str, seed: int = 4):
    """Learn 128 steps, check that the VAE update changed ``trained_parameters(model)`` (a list of
    tensors), save, load, check that the loaded model acts as the trained one; returns the loaded
    model for the option's own checks."""
    before = [parameter.detach().clone() for parameter in trained_parameters(model)]
    model.learn(128)
    after = [parameter.detach() for parameter in trained_parameters(model)]
    assert any(not torch.equal(a, b) for a, b in zip(before, after))  # the VAE update trains them
    actions = rollout_actions(model, seed=seed)[0]
    model.save(tmp_path / name)
    loaded = SeCBADPPO.load(tmp_path / name)
    np.testing.assert_array_equal(rollout_actions(loaded, seed=seed)[0], actions)
    return loaded


def test_registered_algorithm_names():
    assert set(ALGOS) == {"secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo", "oracle_ppo", "ppo", "recurrent_ppo"}
    assert ALGOS["secbad_ppo"] is SeCBADPPO and ALGOS["varibad_ppo"] is VariBADPPO


def test_paper_defaults():
    model = small_model(n_steps=64)
    assert (model.learning_rate, model.clip_range(1.0), model.ent_coef, model.vf_coef, model.max_grad_norm) == (
        7e-4,
        0.1,
        0.01,
        0.5,
        0.5,
    )
    assert model.policy.net_arch == dict(pi=[128, 128], vf=[128, 128])
    assert model.policy.activation_fn is torch.nn.Tanh
    assert model.segment_source == "context" and model.rollout_belief == "sample" and model.predict_belief == "map"
    assert model.policy.estimator_kwargs["hazard"] == {"name": "clipped_normal", "mean": 20.0, "std": 4.0, "min_length": 8}
    vae_parameters = {id(p) for p in model.policy.vae.parameters()}
    assert not vae_parameters & {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}


def test_learn_logs_vae_and_detection_metrics(tmp_path):
    import csv

    from stable_baselines3.common.logger import configure

    model = small_model(env=grid_env(max_episode_steps=20))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(192)
    assert isinstance(model.env, BeliefVecEnv)
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    logged = {key for row in rows for key, value in row.items() if value != ""}
    # the rollout's numbers carry the name of the posterior that made them (here the context's)
    group = "rollout_context_posterior"
    expected = {"vae/loss", "vae/kl", "vae/reward", "vae/context", f"{group}/posterior_entropy"}
    expected |= {f"{group}/{key}" for key in ("f1", "f1_effective", "mean_delay", "false_alarms_per_100")}
    expected |= {f"{group}/{key}" for key in ("map_accuracy", "map_accuracy_effective")}
    assert expected <= logged, expected - logged
    assert not any(key.startswith("belief/") for key in logged)
    accuracy = [float(row[f"{group}/map_accuracy"]) for row in rows if row[f"{group}/map_accuracy"]]
    entropy = [float(row[f"{group}/posterior_entropy"]) for row in rows if row[f"{group}/posterior_entropy"]]
    assert accuracy and all(0.0 <= value <= 1.0 for value in accuracy)
    # the mean over the rollout's steps of the entropy (nats) of a posterior over top_k = 8 slots
    assert entropy and all(0.0 <= value <= np.log(8) for value in entropy)
    # VAE gradients never reach PPO's clipping
    assert all(p.grad is None for p in model.policy.vae.parameters())


def test_trajectory_detection_callback_logs_what_evaluate_measures(tmp_path):
    """The callback's detection of the trajectory posterior (the one predict uses) on a held-out
    episode equals evaluate.py's, computed by its own single-env loop on the same seed."""
    import csv

    from stable_baselines3.common.logger import configure

    from sb3_secbad.ppo import TrajectoryDetectionCallback

    # the exact hazard: on this tiny run its G*_t changes within the episode (the test needs detections)
    model = small_model(env=grid_env(max_episode_steps=30), trajectory_hazard="same")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = TrajectoryDetectionCallback(eval_freq=64, n_episodes=1, seed=7)
    model.learn(128, callback=callback)
    assert [entry["timesteps"] for entry in callback.history] == [64, 128]
    header = next(csv.reader(open(tmp_path / "progress.csv")))
    for key in (
        "f1_effective",
        "f1",
        "mean_delay_effective",
        "false_alarms_per_100_effective",
        "map_accuracy_effective",
        "return",
        "seconds",
    ):
        assert f"eval_trajectory_posterior/{key}" in header
    summary = callback.evaluate()
    # the callback's env is the training env's spec (its keyword arguments and time limit)
    assert callback.eval_env.envs[0].unwrapped.shape == (2, 3)
    grid = dict(shape=(2, 3), max_episode_steps=30, segment_params=GRID["segment_params"])
    expected, _ = evaluate_on(model, grid, seed=7)
    assert summary["n_changes"] >= 1 and summary["n_detections"] >= 1
    for key in (
        "f1",
        "f1_effective",
        "false_alarms_per_100_effective",
        "map_accuracy",
        "map_accuracy_effective",
        "n_changes_effective",
    ):
        assert summary[key] == pytest.approx(expected[key]), key
    assert summary["return"] == pytest.approx(expected["return_mean"])


def velocity_chain(env):
    return envs.PreviousRewardObservation(envs.StepVelocityObservation(env, keys=("x_velocity",)))


def test_evaluation_env_factory_rebuilds_the_training_envs_wrappers(tmp_path):
    """The callbacks' evaluation env has the zoo's wrapper list (with its arguments) under the
    training env's VecNormalize, and a trained model's detection callback runs on it."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from sb3_secbad.ppo import TrajectoryDetectionCallback
    from sb3_secbad.ppo.callbacks import evaluation_env_factory

    spec_kwargs = dict(max_episode_steps=20)
    training = VecNormalize(
        make_vec_env("SeCBAD-CheetahVel-v0", n_envs=2, seed=0, wrapper_class=velocity_chain, env_kwargs=spec_kwargs),
        norm_obs=False,
    )
    env = evaluation_env_factory(training)()
    assert isinstance(env, envs.PreviousRewardObservation) and isinstance(env.env, envs.StepVelocityObservation)
    assert env.env.keys == ("x_velocity",) and env.spec.max_episode_steps == 20
    observation, _ = env.reset(seed=0)
    assert observation["observation"].shape == (18,) and observation["observation"][-1] == 0.0
    observation, _, _, _, info = env.step(env.action_space.sample())
    assert observation["observation"][-1] == pytest.approx(info["x_velocity"])
    model = small_model(env=training)
    callback = TrajectoryDetectionCallback(eval_freq=64, n_episodes=1)
    model.learn(64, callback=callback)
    assert len(callback.history) == 1 and callback.eval_env.observation_space == training.observation_space
    # an env not built by make_vec_env (no Monitor): the spec with PreviousRewardObservation
    plain = DummyVecEnv([lambda: envs.PreviousRewardObservation(gym.make("SeCBAD-CheetahVel-v0"))])
    assert evaluation_env_factory(plain)().observation_space["observation"].shape == (17,)


class NeedsScale(gym.ObservationWrapper):
    def __init__(self, env, scale):
        super().__init__(env)
        self.scale = scale

    def observation(self, observation):
        return observation * self.scale


def test_evaluation_env_factory_names_a_wrapper_it_cannot_rebuild():
    from sb3_secbad.ppo.callbacks import evaluation_env_factory

    training = make_vec_env(
        "SeCBAD-CheetahVel-v0", n_envs=1, wrapper_class=lambda env: envs.PreviousRewardObservation(NeedsScale(env, 2.0))
    )
    with pytest.raises(ValueError, match="cannot rebuild the training env's wrapper NeedsScale from the arguments"):
        evaluation_env_factory(training)()


def evaluate_on(model, env_kwargs, seed):
    """evaluate.py's single-episode loop on a grid world with these keyword arguments."""
    from sb3_secbad.cli import evaluate
    from sb3_secbad.inference import detection_summary

    env = make_vec_env("SeCBAD-GridWorld-v0", n_envs=1, wrapper_class=envs.PreviousRewardObservation, env_kwargs=env_kwargs)
    episode = evaluate.run_episode(model, env, seed, deterministic=True)
    result = detection_summary([episode], 5, env.get_attr("change_spec")[0])
    result["return_mean"] = float(episode.reward.sum())
    return result, episode


def test_buffer_never_exceeds_its_size():
    model = small_model(vae_buffer_size=2, env=grid_env(n_envs=2, max_episode_steps=10))
    model.learn(200)
    assert len(model.vae_buffer) == 2
    episode = model.vae_buffer.episodes[-1]
    # 10 actions: 11 states, the last without an action
    assert episode.obs.shape == (11, 2) and episode.actions.shape == (11, 5) and episode.segment_start[0]
    np.testing.assert_array_equal(episode.actions[:-1].sum(axis=1), 1.0)  # one-hot discrete actions


@pytest.mark.parametrize("source", ["context", "oracle", "trajectory"])
def test_each_segment_source_trains(source):
    model = small_model(segment_source=source, env=grid_env(max_episode_steps=30))
    model.learn(128)
    assert model.env.estimator.segment_source == source
    assert np.isfinite(model.logger.name_to_value["vae/loss"])
    if source == "trajectory":
        assert model.vae_buffer.episodes[-1].segmentation is not None


def test_predict_resets_at_episode_start_and_sizes_state_from_batch():
    model = small_model()
    obs = {"observation": np.zeros((3, 2), np.float32), "previous_reward": np.zeros((3, 1), np.float32)}
    actions, state = model.predict(obs)
    assert actions.shape == (3,) and state.n_envs == 3
    for _ in range(5):
        actions, state = model.predict(obs, state=state, episode_start=np.zeros(3, bool))
    assert state.estimator.map_length().tolist() == [6, 6, 6]
    _, state = model.predict(obs, state=state, episode_start=np.array([False, True, False]))
    assert state.estimator.map_length().tolist() == [7, 1, 7]
    single, _ = model.predict({"observation": np.zeros(2, np.float32), "previous_reward": np.zeros(1, np.float32)})
    assert np.asarray(single).shape == ()


def test_predict_never_touches_the_rollout_estimator():
    model = small_model()
    model.learn(64)
    hidden = model.env.estimator.hidden.clone()
    rollout_actions(model, seed=3, n_steps=20)
    torch.testing.assert_close(model.env.estimator.hidden, hidden)


def test_save_load_same_actions_and_evaluate_policy(tmp_path):
    model = small_model()
    model.learn(128)
    before, _ = rollout_actions(model, seed=5)
    model.save(tmp_path / "secbad")
    loaded = SeCBADPPO.load(tmp_path / "secbad")
    after, _ = rollout_actions(loaded, seed=5)
    np.testing.assert_array_equal(before, after)
    for name, tensor in model.policy.state_dict().items():
        torch.testing.assert_close(loaded.policy.state_dict()[name], tensor)
    assert loaded.vae_optimizer.state_dict()["state"].keys() == model.vae_optimizer.state_dict()["state"].keys()
    mean, std = evaluate_policy(loaded, grid_env(seed=9), n_eval_episodes=2)
    assert np.isfinite(mean) and std >= 0
    # a loaded model keeps learning on a new env
    loaded.set_env(grid_env(seed=10))
    loaded.learn(64)


def test_settings_are_stored_once_and_survive_loading(tmp_path):
    """The belief settings live on the algorithm (the policy's are derived from them); what was read
    from the env at set-up (the hazard of ``hazard="env"``, the context size) is saved with the model,
    so loading needs no env and an env with other segments does not change the trained prior."""
    model = small_model()
    assert model.policy_kwargs == {}  # the user's policy_kwargs, unchanged
    assert model.resolved.segment_hazard == {"name": "clipped_normal", "mean": 20.0, "std": 4.0, "min_length": 8}
    assert model.resolved.context_dim == 2 and model.policy.context_dim == 2  # the goal cell
    assert model.belief_policy_kwargs()["estimator_kwargs"]["hazard"] == model.resolved.segment_hazard
    model.save(tmp_path / "model")
    shifted = grid_env(segment_params={"mean": 6, "std": 1, "min_length": 2})
    for loaded in (SeCBADPPO.load(tmp_path / "model"), SeCBADPPO.load(tmp_path / "model", env=shifted)):
        assert loaded.policy_kwargs == {} and loaded.resolved.segment_hazard == model.resolved.segment_hazard
        assert loaded.policy.estimator_kwargs == model.policy.estimator_kwargs


def test_empirical_hazard_is_the_env_processs_monte_carlo_hazard(tmp_path):
    """``hazard="empirical"`` (the paper's "prior 2"): the hazard of lengths drawn from the env's
    segment process, close to the exact hazard of its spec (clipped normal, mean 20, std 4, at
    least 8) within Monte-Carlo error, and saved with the model."""
    from sb3_secbad.inference import ClippedNormalHazard, LengthDistributionHazard

    model = small_model(hazard="empirical")
    assert isinstance(model.resolved.segment_hazard, LengthDistributionHazard)
    lengths = np.arange(8, 27)  # where the pmf has mass (below 8: none; past 26: the tail, < 1 %)
    np.testing.assert_allclose(model.resolved.segment_hazard(lengths), ClippedNormalHazard(20, 4, 8)(lengths), atol=0.02)
    assert model.resolved.segment_hazard(np.arange(1, 8)).max() == 0.0  # no segment is shorter than 8
    model.save(tmp_path / "model")
    loaded = SeCBADPPO.load(tmp_path / "model")
    np.testing.assert_array_equal(loaded.resolved.segment_hazard(lengths), model.resolved.segment_hazard(lengths))
    with pytest.raises(ValueError, match="hazard: expected 'env', 'empirical', a float"):
        small_model(hazard="exact")


def test_likelihood_temperature_reaches_predict_and_can_be_replaced_at_load(tmp_path):
    model = small_model(likelihood_temperature=0.5)
    assert model.policy.make_estimator(1).likelihood_temperature == 0.5
    model.save(tmp_path / "model")
    assert SeCBADPPO.load(tmp_path / "model").policy.make_estimator(1).likelihood_temperature == 0.5
    replaced = SeCBADPPO.load(tmp_path / "model", likelihood_temperature=0.25)
    _, state = rollout_actions(replaced, seed=5, n_steps=3)
    assert state.estimator.likelihood_temperature == 0.25
    with pytest.raises(ValueError, match="likelihood_temperature: expected a number in"):
        small_model(likelihood_temperature=2.0)


def test_trajectory_hazard_is_the_prior_of_predict_only(tmp_path):
    """``trajectory_hazard`` sets the prior of the trajectory posterior (``predict``, the
    trajectory source); the context source keeps ``hazard``. ``"constant"`` (the default) keeps the
    mean length of ``hazard``, ``"same"`` is ``hazard``, ``"effective"`` the Monte-Carlo hazard of
    effective segments of the env's process; ``load(trajectory_hazard=...)`` replaces it."""
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    from sb3_secbad.inference import ClippedNormalHazard, ConstantHazard, LengthDistributionHazard

    model = small_model()  # the default: "constant"
    assert model.trajectory_hazard == "constant"
    mean_length = ClippedNormalHazard(20, 4, 8).mean_length()
    assert isinstance(model.resolved.trajectory_segment_hazard, ConstantHazard)
    assert model.resolved.trajectory_segment_hazard.rate == pytest.approx(1 / mean_length)
    assert model.policy.make_estimator(1, segment_source="trajectory").hazard.rate == pytest.approx(1 / mean_length)
    assert model.policy.make_estimator(1).hazard.rate == pytest.approx(1 / mean_length)  # trajectory is the default source
    model.learn(64)  # the rollouts' estimator wraps the env at learn()
    assert model.env.estimator.segment_source == "context" and isinstance(model.env.estimator.hazard, ClippedNormalHazard)
    trained = small_model(segment_source="trajectory", trajectory_hazard="constant")
    trained.learn(64)
    assert isinstance(trained.env.estimator.hazard, ConstantHazard)  # the rollouts' trajectory posterior too
    _, state = rollout_actions(model, seed=5, n_steps=3)
    assert isinstance(state.estimator.hazard, ConstantHazard)

    same = small_model(trajectory_hazard="same")
    assert isinstance(same.policy.make_estimator(1).hazard, ClippedNormalHazard)
    assert small_model(trajectory_hazard=0.02).policy.make_estimator(1).hazard.rate == 0.02
    # the grid world draws a new goal per segment, which may be the last one's
    effective = small_model(trajectory_hazard="effective").resolved.trajectory_segment_hazard
    assert isinstance(effective, LengthDistributionHazard) and effective.mean_length() > mean_length * 1.05

    model.save(tmp_path / "model")
    assert SeCBADPPO.load(tmp_path / "model").resolved.trajectory_segment_hazard == model.resolved.trajectory_segment_hazard
    replaced = SeCBADPPO.load(tmp_path / "model", trajectory_hazard="same")
    assert isinstance(replaced.policy.make_estimator(1).hazard, ClippedNormalHazard)
    small_model(trajectory_hazard="same").save(tmp_path / "same")
    switched = SeCBADPPO.load(tmp_path / "same", env=grid_env(), trajectory_hazard="effective")
    assert isinstance(switched.resolved.trajectory_segment_hazard, LengthDistributionHazard)  # not the stored one
    assert SeCBADPPO.load(tmp_path / "same").resolved.trajectory_segment_hazard == small_model().resolved.segment_hazard
    # a model saved before the derived settings were grouped in `resolved` (the four one by one)
    # loads with them grouped, and acts as the model it was saved from
    data, params, variables = load_from_zip_file(tmp_path / "model")
    resolved = data.pop("resolved")
    data.update(
        segment_hazard=resolved.segment_hazard,
        trajectory_segment_hazard=resolved.trajectory_segment_hazard,
        trajectory_hazard_setting=resolved.trajectory_hazard,
        context_dim=resolved.context_dim,
    )
    save_to_zip_file(tmp_path / "ungrouped.zip", data=data, params=params, pytorch_variables=variables)
    ungrouped = SeCBADPPO.load(tmp_path / "ungrouped")
    assert ungrouped.resolved == model.resolved and not hasattr(ungrouped, "trajectory_hazard_setting")
    assert ungrouped.policy.make_estimator(1).hazard == model.policy.make_estimator(1).hazard
    # with a part of the four missing it stops with a clear error
    data.pop("trajectory_hazard_setting"), data.pop("context_dim")
    save_to_zip_file(tmp_path / "partial.zip", data=data, params=params, pytorch_variables=variables)
    with pytest.raises(ValueError, match=r"stores \['segment_hazard', 'trajectory_segment_hazard'\] one by one.*retrain it"):
        SeCBADPPO.load(tmp_path / "partial")

    with pytest.raises(ValueError, match="trajectory_hazard: expected one of \\['constant', 'same', 'effective'\\], 'env'"):
        small_model(trajectory_hazard="exact")


def test_belief_settings_in_policy_kwargs_are_a_clear_error(tmp_path):
    """The belief settings are options of the algorithm; a file of a version that kept them in
    ``policy_kwargs`` is refused by name, not with a state-dict mismatch."""
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    model = small_model(hazard=0.05)
    model.save(tmp_path / "new")
    data, params, variables = load_from_zip_file(tmp_path / "new")
    data["policy_kwargs"] = {**data["policy_kwargs"], **model.belief_policy_kwargs()}
    save_to_zip_file(tmp_path / "old.zip", data=data, params=params, pytorch_variables=variables)
    with pytest.raises(ValueError, match=r"policy_kwargs: .*got \['vae_kwargs', 'estimator_kwargs', .*retrain it"):
        SeCBADPPO.load(tmp_path / "old")
    with pytest.raises(ValueError, match=r"policy_kwargs: .*got \['predict_belief'\]"):
        small_model(policy_kwargs={"predict_belief": "mean"})


@pytest.mark.parametrize("noise", ["learned", "heteroscedastic", "student_t", "heteroscedastic_student_t"])
def test_learned_decoder_noise_trains_saves_and_loads(tmp_path, noise):
    model = small_model(env=grid_env(max_episode_steps=20), decoder_noise=noise, segment_source="trajectory")
    assert model.policy.vae.decoder_noise == noise

    def reward_parameters(model):  # the noise parameters train with the VAE
        return [p for name, p in model.policy.vae.named_parameters() if "reward" in name]

    loaded = trains_and_reloads(model, reward_parameters, tmp_path, "noise", seed=5)
    assert loaded.decoder_noise == noise and loaded.policy.vae.decoder_noise == noise


def test_save_is_atomic(tmp_path, monkeypatch):
    model = small_model()
    model.save(tmp_path / "model")
    saved = (tmp_path / "model.zip").read_bytes()
    import stable_baselines3.common.base_class as base_class

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(base_class, "save_to_zip_file", interrupted)
    with pytest.raises(KeyboardInterrupt):
        model.save(tmp_path / "model.zip")
    assert (tmp_path / "model.zip").read_bytes() == saved
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]


def test_save_load_continuous_actions(tmp_path):
    env = make_vec_env("SeCBAD-CheetahVel-v0", n_envs=2, seed=0, wrapper_class=envs.PreviousRewardObservation)
    model = small_model(env=env, normalize_states=True)
    model.learn(64)
    kwargs = dict(env_id="SeCBAD-CheetahVel-v0", env_kwargs={}, n_steps=30)
    before, _ = rollout_actions(model, seed=1, **kwargs)
    model.save(tmp_path / "cheetah")
    loaded = SeCBADPPO.load(tmp_path / "cheetah", device="auto")
    after, _ = rollout_actions(loaded, seed=1, **kwargs)
    np.testing.assert_allclose(before, after)
    # the actor-critic saw normalised states, the VAE the raw ones; the statistics travel with the model
    assert model.policy.state_normalizer.count > 50
    torch.testing.assert_close(loaded.policy.state_normalizer.mean, model.policy.state_normalizer.mean)
    stored = model.rollout_buffer.observations["observation"]
    assert abs(float(np.mean(stored))) < 1.0 and float(np.std(stored)) < 3.0
    raw = model.vae_buffer.episodes[-1].obs if len(model.vae_buffer) else model.env.recorder.arrays["obs"][0, :10]
    assert not np.allclose(raw[1], model.policy.state_features(torch.as_tensor(raw[1:2])).numpy()[0])
    assert np.all(np.abs(before) <= 1.0)


def test_varibad_trains_on_whole_episodes_and_oracle_secbad_on_true_segments():
    """On episodes whose context changes, each algorithm's VAE loss is the segment ELBO of its own
    segmentation: VariBAD's one segment per episode (built here by hand), oracle SeCBAD's true
    starts; the two differ."""
    secbad = small_model(SeCBADPPO, env=grid_env(max_episode_steps=60), segment_source="oracle", vae_updates=1)
    varibad = small_model(VariBADPPO, env=grid_env(max_episode_steps=60), vae_updates=1)
    varibad.policy.load_state_dict(secbad.policy.state_dict())
    secbad.learn(128)
    for episode in secbad.vae_buffer.episodes:
        varibad.vae_buffer.add(episode)
    assert any(episode.segment_start.sum() >= 2 for episode in secbad.vae_buffer.episodes)
    losses = {}
    for model in (secbad, varibad):
        model.policy.vae.load_state_dict(secbad.policy.vae.state_dict())
        batch, true_starts, _ = model.vae_buffer.sample(model.vae_batch_size, np.random.default_rng(1), model.device)
        whole_episode = torch.zeros_like(true_starts)
        whole_episode[:, 0] = True
        segmentation = whole_episode if model is varibad else true_starts
        expected = segment_elbo(
            model.policy.vae,
            batch,
            segmentation,
            n_elbo=model.n_elbo,
            n_decode=model.n_decode,
            kl_weight=model.kl_weight,
            generator=torch.Generator().manual_seed(2),
        )["loss"].item()
        model._vae_rng = np.random.default_rng(1)
        model._vae_generator.manual_seed(2)
        losses[model] = model.train_vae()["loss"]
        assert losses[model] == pytest.approx(expected, rel=1e-6)
    assert losses[secbad] != pytest.approx(losses[varibad], rel=1e-3)
    assert varibad.segment_source == "episode"
    # VariBAD also acts with one segment per episode
    _, state = varibad.predict({"observation": np.zeros((1, 2), np.float32), "previous_reward": np.zeros((1, 1), np.float32)})
    assert state.estimator.segment_source == "episode"


def test_fans_ppo_is_a_one_step_varibad(tmp_path):
    """FANSPPO: its VAE loss is the one-step ELBO (one segment per episode, each prefix decoding only
    its own step); the belief it acts on is the GRU re-run over the whole episode so far; it saves,
    loads and evaluates as any SB3 model."""
    model = small_model(FANSPPO, env=grid_env(max_episode_steps=30), vae_updates=1)
    model.learn(128)
    assert model.segment_source == "one_step" and len(model.vae_buffer) > 0
    vae = model.policy.vae
    batch, _, _ = model.vae_buffer.sample(model.vae_batch_size, np.random.default_rng(1), model.device)
    options = dict(n_elbo=model.n_elbo, n_decode=model.n_decode, kl_weight=model.kl_weight)
    expected = segment_elbo(
        vae, batch, episode_segmentation(batch), decode_current=True, generator=torch.Generator().manual_seed(2), **options
    )["loss"].item()
    model._vae_rng, _ = np.random.default_rng(1), model._vae_generator.manual_seed(2)
    assert model.train_vae()["loss"] == pytest.approx(expected, rel=1e-6)

    env = envs.PreviousRewardObservation(gym.make("SeCBAD-GridWorld-v0", **GRID, max_episode_steps=30))
    obs, _ = env.reset(seed=3)
    state, states, actions, rewards = None, [], [], []
    with torch.no_grad():
        for t in range(25):
            action, state = model.predict(obs, state=state, episode_start=np.array([t == 0]), deterministic=True)
            states.append(torch.as_tensor(obs["observation"], dtype=torch.float32))
            if t > 0:
                inputs = vae.embed(torch.stack(states[1:]), torch.cat(actions), torch.as_tensor(rewards, dtype=torch.float32))
                expected_mean = vae.mean_head(vae.encode_sequences(inputs.unsqueeze(0))[0, -1])
            else:
                expected_mean = torch.zeros(vae.latent_dim)
            torch.testing.assert_close(state.estimator.belief("map")[0][0], expected_mean, atol=1e-5, rtol=1e-5)
            actions.append(model.policy.action_features(action))
            obs, _, _, _, _ = env.step(action)
            rewards.append(float(obs["previous_reward"][0]))
    model.save(tmp_path / "fans")
    loaded = FANSPPO.load(tmp_path / "fans")
    assert loaded.source.decode_current_step and loaded.segment_source == "one_step"
    # saved when FANS and VariBAD shared the source name "episode", a FANS model still loads as FANS
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    data, params, variables = load_from_zip_file(tmp_path / "fans")
    data["segment_source"] = "episode"
    save_to_zip_file(tmp_path / "old_fans.zip", data=data, params=params, pytorch_variables=variables)
    assert FANSPPO.load(tmp_path / "old_fans").source.name == "one_step"
    np.testing.assert_array_equal(rollout_actions(loaded, seed=5)[0], rollout_actions(model, seed=5)[0])
    mean, std = evaluate_policy(loaded, grid_env(seed=9), n_eval_episodes=2)
    assert np.isfinite(mean) and std >= 0


def test_decode_current_trains_each_prefix_on_its_own_step_of_the_segmentation(tmp_path):
    """``decode_current=True``: SeCBAD's VAE loss is the segment ELBO of its own segmentation (here
    the true starts) with each prefix decoding only its own step, at the given KL weight; it is
    stored with the model."""
    model = small_model(
        env=grid_env(max_episode_steps=60), segment_source="oracle", vae_updates=1, decode_current=True, kl_weight=1.0
    )
    model.learn(128)
    batch, true_starts, _ = model.vae_buffer.sample(model.vae_batch_size, np.random.default_rng(1), model.device)
    options = dict(n_elbo=model.n_elbo, n_decode=model.n_decode, kl_weight=1.0, generator=torch.Generator().manual_seed(2))
    expected = segment_elbo(model.policy.vae, batch, true_starts, decode_current=True, **options)["loss"].item()
    whole_segment = segment_elbo(
        model.policy.vae, batch, true_starts, **{**options, "generator": torch.Generator().manual_seed(2)}
    )["loss"].item()
    model._vae_rng, _ = np.random.default_rng(1), model._vae_generator.manual_seed(2)
    assert model.train_vae()["loss"] == pytest.approx(expected, rel=1e-6)
    assert expected != pytest.approx(whole_segment, rel=1e-3)
    model.save(tmp_path / "current")
    loaded = SeCBADPPO.load(tmp_path / "current")
    assert loaded.decode_current and loaded.kl_weight == 1.0 and not small_model().decode_current


def test_unsupported_observation_spaces():
    with pytest.raises(
        ValueError, match="expected a Dict with keys 'observation' .* and 'previous_reward'.*envs.PreviousRewardObservation"
    ):
        SeCBADPPO("SeCBADPolicy", make_vec_env("SeCBAD-GridWorld-v0", n_envs=1))
    image = gym.spaces.Dict(
        {"observation": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8), "previous_reward": gym.spaces.Box(-1, 1, (1,))}
    )

    class ImageEnv(gym.Env):
        observation_space = image
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            return image.sample(), {"context": np.zeros(1, np.float32)}

        def step(self, action):
            return image.sample(), 0.0, False, False, {}

    with pytest.raises(ValueError, match="images are not supported"):
        SeCBADPPO("SeCBADPolicy", ImageEnv())
    with pytest.raises(ValueError, match="segment_source: expected one of \\['context', 'oracle', 'trajectory'\\], got 'x'"):
        small_model(segment_source="x")
    with pytest.raises(ValueError, match="rollout_belief: expected one of"):
        small_model(rollout_belief="best")
    with pytest.raises(
        ValueError,
        match="decoder_noise: expected one of \\['unit', 'learned', 'heteroscedastic', 'student_t', "
        "'heteroscedastic_student_t'\\], got 'x'",
    ):
        small_model(decoder_noise="x")
    model = small_model()
    with pytest.raises(ValueError, match="observation: expected a dict with keys 'observation' and 'previous_reward'"):
        model.predict(np.zeros(2, np.float32))


def test_short_training_improves_return():
    """A goal that never moves: the policy must learn to walk there and stay (seconds)."""
    fixed_goal = dict(goal_cells=[(1, 2)], max_episode_steps=30)
    model = small_model(env=grid_env(n_envs=8, **fixed_goal), batch_size=128, n_epochs=4, learning_rate=3e-3)
    untrained, _ = evaluate_policy(model, grid_env(n_envs=4, seed=100, **fixed_goal), n_eval_episodes=20)
    model.learn(2048)
    trained, _ = evaluate_policy(model, grid_env(n_envs=4, seed=100, **fixed_goal), n_eval_episodes=20)
    # the optimum is about 0.9 x 29 steps on the goal; a random walk about 0.23 per step
    assert trained > untrained + 10.0
    assert trained > 20.0


def test_running_normalizer_matches_batch_statistics():
    from sb3_secbad.ppo.policies import RunningNormalizer

    normalizer = RunningNormalizer(3)
    generator = torch.Generator().manual_seed(0)
    batches = [torch.randn(8, 3, generator=generator) * torch.tensor([1.0, 5.0, 0.1]) + 2.0 for _ in range(40)]
    for batch in batches:
        normalizer.update(batch)
    values = torch.cat(batches).double()
    torch.testing.assert_close(normalizer.mean.double(), values.mean(dim=0), atol=1e-5, rtol=0)
    torch.testing.assert_close(normalizer.var.double(), values.var(dim=0, unbiased=False), rtol=1e-4, atol=1e-6)
    normalised = normalizer(values.float())
    assert normalised.abs().max() <= 10.0
    torch.testing.assert_close(normalised.mean(dim=0), torch.zeros(3), atol=1e-3, rtol=0)


def test_reward_normalisation_with_an_eval_callback():
    """VecNormalize(norm_reward=True) under the belief wrapper: EvalCallback synchronises its
    statistics into a VecNormalize eval env (the two stacks match layer by layer)."""
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    train_env = VecNormalize(grid_env(), norm_obs=False, norm_reward=True)
    eval_env = VecNormalize(grid_env(n_envs=1, seed=5), norm_obs=False, norm_reward=False, training=False)
    model = small_model(env=train_env)
    callback = EvalCallback(eval_env, n_eval_episodes=1, eval_freq=32, verbose=0)
    model.learn(128, callback=callback)
    assert isinstance(model.env, BeliefVecEnv) and model.get_env() is train_env
    assert np.isfinite(callback.last_mean_reward) and eval_env.ret_rms.count == train_env.ret_rms.count > 1
    assert model.get_vec_normalize_env() is train_env


def _one_rollout(model):
    """Collect one rollout without any update (the VAE stays as it was while rewards were paid)."""
    for env in getattr(model.env, "envs", []):  # the model's set-up reset is not part of the rollout
        if isinstance(getattr(env, "env", None), ContextLog):
            env.env.contexts.clear()
    _, callback = model._setup_learn(model.n_steps * model.n_envs, None)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer.rewards.copy()


def _recomputed_bonus(model, weight, episode_length):
    """The bonus w (r_p - r_hat_p)^2 of every rollout step from the recorded episodes, with the belief
    the policy acted on re-encoded from scratch: the whole GRU run over the current true segment's
    transitions (``nn.GRU`` on the sequence, not the estimator's stepwise candidates)."""
    vae = model.policy.vae
    n_envs, bonus = model.n_envs, np.zeros((model.n_steps, model.n_envs), dtype=np.float32)
    episodes = list(model.vae_buffer.episodes)
    with torch.no_grad():
        for index, episode in enumerate(episodes):
            env, rollout_episode = index % n_envs, index // n_envs
            obs, actions, rewards = (torch.as_tensor(x) for x in (episode.obs, episode.actions, episode.rewards))
            for p in range(episode_length):
                starts = [q for q in range(1, p + 1) if episode.segment_start[q]]
                first = starts[-1] if starts else 1  # transitions first..p (row q: s_{q-1} -> s_q)
                if p >= first:
                    inputs = vae.embed(obs[first : p + 1], actions[first - 1 : p], rewards[first - 1 : p])
                    hidden = vae.encode_sequences(inputs.unsqueeze(0))[0, -1]
                    mean = vae.mean_head(hidden)
                else:
                    mean = torch.zeros(vae.latent_dim)
                predicted = vae.reward_decoder(torch.cat([obs[p], actions[p], obs[p + 1]]), mean)
                bonus[rollout_episode * episode_length + p, env] = weight * float(rewards[p] - predicted[0]) ** 2
    return bonus


def test_exploration_bonus_is_the_reward_error_under_the_acted_belief():
    length, weight = 16, 0.7
    env_kwargs = dict(max_episode_steps=length, segment_params={"mean": 6, "std": 1, "min_length": 3})
    common = dict(n_steps=2 * length, segment_source="oracle", rollout_belief="map")
    # built and rolled out one after the other: construction seeds torch's global generator
    plain = small_model(env=grid_env(**env_kwargs), **common)
    env_rewards = _one_rollout(plain)
    shaped = small_model(env=grid_env(**env_kwargs), exploration_bonus=weight, **common)
    shaped_rewards = _one_rollout(shaped)
    # the same seeds, the same policy: the bonus changes the rewards PPO learns from, nothing else
    np.testing.assert_array_equal(plain.rollout_buffer.actions, shaped.rollout_buffer.actions)
    assert any(episode.segment_start[1:].any() for episode in shaped.vae_buffer.episodes)
    expected = _recomputed_bonus(shaped, weight, length)
    assert expected.min() > 0
    np.testing.assert_allclose(shaped_rewards - env_rewards, expected, rtol=1e-4, atol=1e-6)
    # the VAE and the Monitor keep the env's own rewards
    for plain_episode, shaped_episode in zip(plain.vae_buffer.episodes, shaped.vae_buffer.episodes):
        np.testing.assert_array_equal(plain_episode.rewards, shaped_episode.rewards)
    # the mean bonus per step reaches the SB3 logger (record_mean: until the next dump)
    np.testing.assert_allclose(shaped.logger.name_to_value["belief/exploration_bonus"], expected.mean(), rtol=1e-4)


def test_exploration_weight_falls_linearly_to_zero():
    model = small_model(exploration_bonus=2.0, exploration_fraction=0.4)
    for remaining, expected in ((1.0, 2.0), (0.9, 1.5), (0.7, 0.5), (0.6, 0.0), (0.1, 0.0)):
        assert model.exploration_schedule(remaining) == pytest.approx(expected)

    class WeightSpy(BaseCallback):
        def _on_rollout_start(self) -> None:
            paid.append(self.model.env.exploration_weight)

        def _on_step(self) -> bool:
            return True

    paid = []
    model.learn(4 * 64, callback=WeightSpy())  # rollouts of 64 steps at 0, 25, 50 and 75 % of the run
    assert paid == pytest.approx([2.0, 2.0 * (1 - 0.25 / 0.4), 0.0, 0.0])
    assert small_model().exploration_schedule(1.0) == 0.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(exploration_bonus=-1.0), "exploration_bonus: expected a finite number >= 0, got -1.0"),
        (dict(exploration_bonus=float("nan")), "exploration_bonus: expected a finite number >= 0, got nan"),
        (dict(exploration_fraction=0.0), "exploration_fraction: expected a number in (0, 1], got 0.0"),
        (
            dict(exploration_bonus=1.0, decode_reward=False, decode_state=True),
            "exploration_bonus: the reward-error bonus needs the reward decoder",
        ),
        (dict(context_guidance=1.5), "context_guidance: expected a number in [0, 1], got 1.5"),
        (dict(context_guidance_fraction=0.0), "context_guidance_fraction: expected a number in (0, 1], got 0.0"),
    ],
)
def test_exploration_bonus_arguments(kwargs, message):
    with pytest.raises(ValueError) as error:
        small_model(**kwargs)
    assert message in str(error.value)


class ContextLog(gym.Wrapper):
    """Keeps every ``info["context"]`` the env reports (resets and steps), for the hint tests."""

    def __init__(self, env):
        super().__init__(env)
        self.contexts = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.contexts.append(np.asarray(info["context"], dtype=np.float64).copy())
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.contexts.append(np.asarray(info["context"], dtype=np.float64).copy())
        return obs, reward, terminated, truncated, info


def logged_grid_env(length=16):
    def wrap(env):
        return envs.PreviousRewardObservation(ContextLog(env))

    return make_vec_env(
        "SeCBAD-GridWorld-v0", n_envs=2, seed=0, wrapper_class=wrap, env_kwargs={**GRID, "max_episode_steps": length}
    )


def _logged_contexts(model, env_index, length=16):
    """The contexts of one env in the order the policy saw its observations (a finished episode's
    last context belongs to its terminal observation, which the policy never acts on)."""
    log = model.env.venv.envs[env_index].get_wrapper_attr("contexts")
    seen = []
    for start in range(0, len(log), length + 1):
        seen += log[start : start + length]  # reset + (length - 1) steps; the last step is terminal
    return np.array(seen)


def test_context_guidance_shows_the_normalised_context_and_keeps_guided_episodes_from_the_vae():
    model = small_model(env=logged_grid_env(), context_guidance=1.0, context_guidance_fraction=1.0)
    assert "context_hint" in model.policy.observation_space.spaces
    _one_rollout(model)  # the first rollout starts at progress 0: every episode is guided
    prior = model.env.get_attr("context_prior", indices=[0])[0]
    hints = model.rollout_buffer.observations["context_hint"]  # (n_steps, n_envs, context_dim + 1)
    for env_index in range(model.n_envs):
        contexts = _logged_contexts(model, env_index)[: model.n_steps]
        np.testing.assert_allclose(hints[:, env_index, :-1], (contexts - prior["mean"]) / prior["std"], rtol=1e-5, atol=1e-6)
        assert np.all(hints[:, env_index, -1] == 1.0)
    assert len(model.vae_buffer) == 0 and model.logger.name_to_value["belief/guided_episodes"] == 1.0


def test_context_guidance_probability_mixes_whole_episodes():
    model = small_model(env=logged_grid_env(length=8), context_guidance=0.5, context_guidance_fraction=1.0, n_steps=160)
    _one_rollout(model)
    hints = model.rollout_buffer.observations["context_hint"]
    flags = hints[..., -1]
    per_episode = flags.T.reshape(model.n_envs, -1, 8)  # 20 episodes of 8 steps per env
    assert np.all(per_episode == per_episode[..., :1])  # whole episodes are guided or not
    assert np.all(hints[flags == 0] == 0.0)
    guided = int(per_episode[..., 0].sum())
    assert 0 < guided < per_episode[..., 0].size
    # every episode ended inside the rollout: the unguided ones went to the VAE, the guided ones did not
    assert len(model.vae_buffer) == int((per_episode[..., 0] == 0).sum())


def test_guidance_layer_marks_episodes_and_hints_their_terminal_observations():
    """The guidance layer alone: a guided episode's hint is its normalised context and 1, also in
    its terminal observation (PPO's bootstrap); its last step says it was guided; with probability
    0 every hint is zero; the belief layer refuses an env without the hint its policy expects."""
    from sb3_secbad.ppo.belief_vec_env import BeliefVecEnv
    from sb3_secbad.ppo.buffers import EpisodeBuffer
    from sb3_secbad.ppo.guidance import ContextGuidanceVecEnv

    mean, std = np.array([1.0, -1.0]), np.array([2.0, 4.0])
    for probability in (1.0, 0.0):
        env = ContextGuidanceVecEnv(grid_env(max_episode_steps=5), (mean, std), lambda _: probability, seed=0)
        obs = env.reset()
        contexts = np.stack([info["context"] for info in env.venv.reset_infos])
        expected = np.concatenate([(contexts - mean) / std, np.ones((2, 1))], axis=1) * probability
        np.testing.assert_allclose(obs["context_hint"], expected, rtol=1e-6)
        for step in range(5):
            obs, _, dones, infos = env.step(np.array([env.action_space.sample() for _ in range(2)]))
        assert dones.all() and all(info["guided_episode"] == bool(probability) for info in infos)
        for info in infos:
            hint = info["terminal_observation"]["context_hint"]
            normalised = (np.asarray(info["context"], dtype=np.float32) - mean) / std
            np.testing.assert_allclose(hint, np.append(normalised, 1.0) * probability, rtol=1e-6)
    policy = small_model(context_guidance=1.0).policy
    with pytest.raises(ValueError, match="venv: the policy's observations have 'context_hint' and the env's do not"):
        BeliefVecEnv(grid_env(), policy, "context", "map", EpisodeBuffer(4))


def test_guided_model_predicts_without_the_context(tmp_path):
    model = small_model(env=logged_grid_env(), context_guidance=1.0)
    model.learn(64)
    seen = []
    extractor = model.policy.pi_features_extractor
    original = extractor.forward
    extractor.forward = lambda observations: (seen.append(observations["context_hint"].clone()), original(observations))[1]
    actions, _ = rollout_actions(model, seed=3, n_steps=10)
    assert len(seen) == 10 and all(float(hint.abs().max()) == 0.0 for hint in seen)
    model.save(tmp_path / "guided")
    loaded = SeCBADPPO.load(tmp_path / "guided")
    np.testing.assert_array_equal(rollout_actions(loaded, seed=3, n_steps=10)[0], actions)
    assert model.guidance_schedule(0.5) < 1.0 and small_model().policy.observation_space.spaces.keys() == {
        "observation",
        "previous_reward",
        "belief",
    }


def test_uncapped_segment_lengths_record_whole_posteriors():
    """Without a cap the recorded posterior grows with the longest episode in progress (it was cut
    at a fixed 1000 columns), so every segmentation drawn for the VAE starts inside its episode."""
    model = small_model(env=grid_env(max_episode_steps=150), max_segment_length=None, top_k=4, segment_source="trajectory")
    model.learn(320)
    recorder = model.env.recorder
    assert recorder.posterior_width >= 150
    # the slots of every row recorded so far (the episodes in progress) hold the whole mass, and
    # no length beyond the width of the table the episode will be handed back as
    lengths = recorder.arrays["posterior_lengths"][:, : recorder.steps.min()]
    probabilities = recorder.arrays["posterior_probs"][:, : recorder.steps.min()]
    np.testing.assert_allclose(probabilities.sum(axis=-1), 1.0, atol=1e-4)
    assert lengths.max() <= recorder.posterior_width
    episodes = list(model.vae_buffer.episodes)
    assert episodes and all(episode.segmentation[:, 0].all() for episode in episodes)


def test_optuna_samplers_give_constructor_arguments():
    """Every belief-family algorithm has an rl-zoo3 sampler, and what it samples the algorithm takes."""
    import optuna
    from stable_baselines3 import PPO

    from sb3_secbad.tuning import SAMPLERS

    assert set(SAMPLERS) == {"secbad_ppo", "varibad_ppo", "fans_ppo", "dynamite_ppo"}
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for algo, sampler in SAMPLERS.items():
        params = sampler(study.ask(), n_actions=2, n_envs=8, additional_args={})
        # a subclass's **kwargs go to its bases' constructors
        constructors = [klass.__init__ for klass in ALGOS[algo].__mro__ if "__init__" in vars(klass)]
        accepted = set().union(*(inspect.signature(init).parameters for init in constructors + [PPO.__init__]))
        assert "decoder_noise" in params and set(params) <= accepted, (algo, set(params) - accepted)


def test_the_exploration_bonus_is_a_layer_of_its_own():
    from sb3_secbad.ppo.exploration import ExplorationBonusVecEnv

    train_env = grid_env()
    model = small_model(env=train_env, exploration_bonus=0.5)
    model.learn(64)
    assert isinstance(model.env, ExplorationBonusVecEnv) and isinstance(model.env.venv, BeliefVecEnv)
    assert model.get_env() is train_env and model._rollout_layers() == [model.env, model.env.venv]
    assert isinstance(small_model(env=grid_env()).learn(64).env, BeliefVecEnv)  # no bonus, no layer
    with pytest.raises(
        ValueError, match="venv: expected the BeliefVecEnv whose transitions the bonus scores, got DummyVecEnv"
    ):
        ExplorationBonusVecEnv(grid_env(), lambda progress: 1.0)
