"""The detection bound: the envs' exact reward likelihoods against Monte Carlo of the envs' own reward
computation, the grid filter over (G_t, c) against brute force, and ``evaluate.py --detection-bound``."""

import json
import pathlib

import gymnasium as gym
import numpy as np
import pytest
from test_gridworld_belief import brute_force

import envs
from envs.likelihood import REWARD_RESOLUTION, uniform_context_grid
from envs.rtc.traces import LinkTrace
from sb3_secbad.inference import (
    ClippedNormalHazard,
    EpisodeTrace,
    categorical_length_posterior,
    categorical_segment_posterior,
    detection_summary,
    hazard_from_spec,
    held_map_length,
)

N_DRAWS = 200_000
TRACE = pathlib.Path(envs.__file__).parent / "rtc" / "trace_files" / "staircase.json"


def interval_probability(env, info, context, edges):
    """P(reward in each bin of ``edges``) from the env's reward likelihood, integrated on a fine
    grid inside each bin."""
    probabilities = []
    for low, high in zip(edges[:-1], edges[1:]):
        points = np.linspace(low, high, 201)
        density = np.array([np.exp(env.reward_log_likelihood(r, info, context[None])[0]) for r in points])
        probabilities.append(np.trapezoid(density, points))
    return np.array(probabilities)


def assert_matches_monte_carlo(env, info, context, rewards):
    """The likelihood's mass in 12 bins between the 2nd and 98th percentile of ``rewards`` (drawn
    with the env's own reward computation) within 4.5 Monte Carlo standard errors (+ 0.002)."""
    edges = np.quantile(rewards, np.linspace(0.02, 0.98, 13))
    expected = np.histogram(rewards, edges)[0] / rewards.size
    got = interval_probability(env, info, context, edges)
    tolerance = 4.5 * np.sqrt(expected * (1 - expected) / rewards.size) + 0.002
    np.testing.assert_array_less(np.abs(got - expected), tolerance)


#: the Ant's control and contact costs and survive bonus of a step
ANT_TERMS = {"reward_ctrl": -0.3, "reward_contact": -0.01, "reward_survive": 1.0}
MUJOCO_CASES = [
    # env id, info of the step, latent context
    ("SeCBAD-AntDir-v0", {"x_velocity": 1.2, "y_velocity": -0.7, **ANT_TERMS}, 5.9),
    # moving almost backwards: g = cos - 0.2 |sin| has four roots for values below -1
    ("SeCBAD-AntDir-v0", {"x_velocity": -0.9, "y_velocity": 0.05, **ANT_TERMS}, 0.1),
    ("SeCBAD-CheetahVel-v0", {"x_velocity": 2.0, "reward_ctrl": -0.4}, 2.05),
    ("SeCBAD-CheetahGoal-v0", {"x_position": -1.0, "reward_ctrl": -0.1}, 0.5),
]


@pytest.mark.parametrize("env_id, info, latent", MUJOCO_CASES)
def test_mujoco_reward_likelihood_matches_monte_carlo_of_the_task_term(env_id, info, latent):
    env = gym.make(env_id).unwrapped
    rng = np.random.default_rng(0)
    noisy = latent + env.process.noise_std * rng.standard_normal(N_DRAWS)
    rewards = np.array([env.reward_given_context(info, np.array([x])) for x in noisy])
    base_terms = sum(value for key, value in info.items() if key.startswith("reward_"))
    # the reward is the base env's terms plus the task term, computed as the env's step does
    assert rewards[0] == pytest.approx(base_terms + env._task_term(info, noisy[:1]))
    assert_matches_monte_carlo(env, info, np.array([latent]), rewards)
    env.close()


def test_cheetah_dir_likelihood_is_the_direction_at_the_reward_resolution():
    env = gym.make("SeCBAD-CheetahDir-v0").unwrapped
    info, contexts = {"x_velocity": 1.5, "reward_ctrl": -0.2}, np.array([[-1.0], [1.0]])
    values = env.reward_log_likelihood(1.5 - 0.2, info, contexts)
    assert values[1] == pytest.approx(-np.log(REWARD_RESOLUTION * np.sqrt(2 * np.pi)))
    assert values[0] < -1e5  # the other direction is ruled out, without -inf
    # at rest nothing is revealed
    resting = env.reward_log_likelihood(-0.2, {"x_velocity": 0.0, "reward_ctrl": -0.2}, contexts)
    assert resting[0] == resting[1]
    # with noise: x_t v ~ N(c v, (noise v)^2 + resolution^2)
    noisy = gym.make("SeCBAD-CheetahDir-v0", noise_std=0.3).unwrapped
    rng = np.random.default_rng(1)
    rewards = (1.0 + 0.3 * rng.standard_normal(N_DRAWS)) * 1.5
    assert_matches_monte_carlo(noisy, {"x_velocity": 1.5}, np.array([1.0]), rewards)


@pytest.mark.parametrize(
    "context, info",
    [
        (np.array([0.55, 0.3]), {"receive_rate": 1.5e6, "delay": 0.12, "loss_rate": 0.01}),
        # the capacity clipped at its low end about half of the time: a point mass in 2 R / C
        (np.array([0.01, 0.5]), {"receive_rate": 1.5e6, "delay": 0.12, "loss_rate": 0.01}),
        # RTT clipped at its high end
        (np.array([0.6, 0.995]), {"receive_rate": 8e5, "delay": 0.3, "loss_rate": 0.0}),
        # a slow sender on a fast link: 2 R / C is the narrower term
        (np.array([0.9, 0.4]), {"receive_rate": 2e4, "delay": 0.15, "loss_rate": 0.0}),
        # nothing received: the reward reveals the RTT only
        (np.array([0.3, 0.7]), {"receive_rate": 0.0, "delay": 0.5, "loss_rate": 1.0}),
    ],
)
def test_rtc_reward_likelihood_matches_monte_carlo_of_the_env_reward(context, info):
    env = gym.make("SeCBAD-RTC-v0").unwrapped
    rng = np.random.default_rng(2)
    noisy = np.clip(context + env.process.noise_std * rng.standard_normal((N_DRAWS, 2)), 0.0, 1.0)
    rewards = np.array([env.reward_given_context(info, x) for x in noisy])
    capacity, rtt = env.conditions_from_context(noisy[0])
    assert rewards[0] == env.reward_of(info["receive_rate"], capacity, info["delay"], rtt, info["loss_rate"])
    assert_matches_monte_carlo(env, info, context, rewards)
    if info["receive_rate"] == 0.0:  # the capacity plays no part
        other = np.array([[0.9, context[1]]])
        assert env.reward_log_likelihood(rewards[0], info, other) == pytest.approx(
            env.reward_log_likelihood(rewards[0], info, context[None])
        )


def test_rtc_likelihood_refuses_a_replayed_trace():
    trace = LinkTrace(durations=[10.0], capacity_bps=[1e6], rtt=[0.1], loss=[0.0])
    env = gym.make("SeCBAD-RTC-v0", trace=trace).unwrapped
    with pytest.raises(ValueError, match="replayed trace has no context process"):
        env.reward_log_likelihood(0.0, {"receive_rate": 1.0, "delay": 0.1, "loss_rate": 0.0}, np.array([[0.5, 0.5]]))


@pytest.mark.parametrize("env_id", envs.REWARD_LIKELIHOOD_IDS)
def test_real_steps_are_likely_under_their_latent_context(env_id):
    """On the env's own steps the likelihood of the true latent context is finite and, summed over a
    segment, beats every grid context farther than 3 noise stds from it (the grid covers the prior)."""
    env = gym.make(env_id)
    base = env.unwrapped
    contexts, log_prior = base.context_grid()
    assert contexts.shape[0] == log_prior.shape[0] and np.isclose(np.logaddexp.reduce(log_prior), 0.0)
    observation, info = env.reset(seed=3)
    rng = np.random.default_rng(3)
    total, latent = np.zeros(contexts.shape[0]), info["latent_context"]
    for _ in range(8):
        observation, reward, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if info["segment_start"]:
            break
        if "reward_task" in info:  # the task term is the reward less the base env's terms
            base_terms = sum(info[key] for key in ("reward_ctrl", "reward_contact", "reward_survive") if key in info)
            assert reward - base_terms == pytest.approx(info["reward_task"], abs=1e-9)
        total += base.reward_log_likelihood(reward, info, contexts)
        assert np.isfinite(base.reward_log_likelihood(reward, info, latent[None].astype(np.float64)))
    distance = np.abs(contexts - latent).max(axis=1)
    if env_id == "SeCBAD-AntDir-v0":
        distance = np.minimum(distance, 2 * np.pi - distance)
    near = distance <= 3 * max(base.process.noise_std, 0.02) + 0.05
    assert total[near].max() > total[~near].max()
    env.close()


def test_envs_without_a_reward_likelihood_say_so():
    env = gym.make("SeCBAD-AntVel-v0").unwrapped
    assert "SeCBAD-AntVel-v0" not in envs.REWARD_LIKELIHOOD_IDS
    with pytest.raises(NotImplementedError, match="AntVelEnv declares no reward likelihood"):
        env.reward_log_likelihood(0.0, {"x_velocity": 0.0, "y_velocity": 0.0}, np.zeros((1, 2)))


def test_uniform_context_grid():
    contexts, log_prior = uniform_context_grid(0.0, 1.0, 4, dim=2)
    assert contexts.shape == (16, 2) and np.allclose(np.exp(log_prior), 1 / 16)
    np.testing.assert_allclose(np.unique(contexts[:, 0]), [0.125, 0.375, 0.625, 0.875])
    with pytest.raises(ValueError, match="n_points: expected an integer >= 1"):
        uniform_context_grid(0.0, 1.0, 0)


def test_grid_filter_matches_brute_force_on_env_likelihoods():
    """The exact filter over (G_t, c) on a CheetahVel grid with a non-uniform prior, against every
    segmentation enumerated with c integrated on the grid."""
    env = gym.make("SeCBAD-CheetahVel-v0").unwrapped
    contexts = np.linspace(-1.0, 1.0, 7)[:, None]
    prior = np.linspace(1.0, 2.0, 7)
    velocities = [0.1, 0.3, -0.2, 0.0, 0.9, 1.1, 0.8, 1.0]
    targets = [0.3, 0.3, 0.3, 0.3, 1.0, 1.0, 1.0, 1.0]
    rows = [np.zeros(7)] + [
        env.reward_log_likelihood(-abs(x - v), {"x_velocity": v}, contexts) for v, x in zip(velocities[1:], targets[1:])
    ]
    hazard = ClippedNormalHazard(3.0, 1.5, 2)
    expected_lengths, expected_beliefs = brute_force(np.array(rows), lambda k: hazard(np.array([k]))[0], prior)
    lengths, beliefs = categorical_segment_posterior(np.array(rows), hazard, np.log(prior))
    np.testing.assert_allclose(lengths, expected_lengths, atol=1e-10, rtol=0)
    np.testing.assert_allclose(beliefs, expected_beliefs, atol=1e-10, rtol=0)
    np.testing.assert_allclose(
        categorical_length_posterior(np.array(rows), hazard, np.log(prior)), expected_lengths, atol=1e-10
    )


def test_held_map_length_holds_a_start_until_another_clearly_wins():
    # two competing starts (lengths 3 vs 1 at t = 3): the MAP flickers, the held estimate does not
    posterior = np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [0.45, 0.0, 0.55, 0.0, 0.0],
            [0.0, 0.5, 0.0, 0.5, 0.0],  # a tie: the held length 4 stays
            [0.9, 0.0, 0.05, 0.0, 0.05],  # the new start wins by log(0.9 / 0.05) = 2.9 nats
        ]
    )
    np.testing.assert_array_equal(held_map_length(posterior, 0.0), [1, 2, 3, 4, 1])
    np.testing.assert_array_equal(held_map_length(posterior, 3.0), [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(held_map_length(posterior, 2.0), [1, 2, 3, 4, 1])
    # the plain MAP at margin 0 wherever there are no ties
    rng = np.random.default_rng(6)
    random = rng.dirichlet(np.ones(7), size=30)
    np.testing.assert_array_equal(held_map_length(random, 0.0), random.argmax(axis=1) + 1)
    # the held length past the table, or without mass, gives way
    np.testing.assert_array_equal(held_map_length(np.array([[0.0, 1.0], [0.0, 1.0]]), 5.0), [2, 2])
    with pytest.raises(ValueError, match="margin: expected a finite value >= 0"):
        held_map_length(posterior, -1.0)
    with pytest.raises(ValueError, match="posterior: expected a \\(T, L\\) array"):
        held_map_length(np.ones(3), 1.0)


def test_map_length_with_a_minimum_segment_longer_than_the_series():
    """H(T) = 0 forbids the cap at T: the unpruned top-k layout gives the same posterior."""
    rows = np.random.default_rng(4).normal(size=(6, 3))
    hazard = ClippedNormalHazard(20.0, 2.0, 10)
    lengths, _ = categorical_segment_posterior(rows, hazard)
    np.testing.assert_allclose(categorical_length_posterior(rows, hazard), lengths, atol=1e-12)
    np.testing.assert_array_equal(lengths.argmax(axis=1) + 1, np.arange(1, 7))


def test_bound_finds_the_changes_of_a_random_action_episode():
    """CheetahVel under random actions: the reward fixes x_t up to a reflection at every step, so the
    exact filter finds every effective change within the tolerance."""
    env = gym.make("SeCBAD-CheetahVel-v0", segment_params={"mean": 40.0, "std": 5.0, "min_length": 20})
    base = env.unwrapped
    contexts, log_prior = base.context_grid()
    _, info = env.reset(seed=5)
    rng = np.random.default_rng(5)
    rows, starts, lengths, latents = [np.zeros(len(contexts))], [True], [1], [info["latent_context"]]
    for _ in range(199):
        _, reward, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        rows.append(base.reward_log_likelihood(reward, info, contexts))
        starts.append(info["segment_start"])
        lengths.append(info["segment_length"])
        latents.append(info["latent_context"])
    map_length = categorical_length_posterior(np.array(rows), hazard_from_spec(base.segment_spec), log_prior).argmax(1) + 1
    episode = EpisodeTrace(
        segment_start=np.array(starts),
        true_length=np.array(lengths),
        latent_context=np.array(latents, dtype=np.float64).reshape(len(starts), -1),
        map_length=map_length,
        reward=np.zeros(len(starts)),
    )
    summary = detection_summary([episode], 5, base.change_spec)
    assert summary["n_changes_effective"] >= 3
    assert summary["recall_effective"] == 1.0 and summary["mean_delay_effective"] <= 2.0
    env.close()


def test_evaluate_prints_the_bound_beside_each_model(tmp_path, cli):
    output = cli.run(
        "evaluate.py",
        "--model",
        "gcc",
        "--env",
        "SeCBAD-RTC-v0",
        "--n-episodes",
        "1",
        "--seed",
        "100",
        "--detection-bound",
        "--hold-margin",
        "2.0",
        "--json",
        tmp_path / "r.json",
        "--markdown",
        tmp_path / "t.md",
        cwd=tmp_path,
    )
    bound = json.loads((tmp_path / "r.json").read_text())["results"]["gcc"]["bound"]
    assert {"f1_effective", "recall", "map_accuracy_effective", "n_changes_effective"} <= set(bound)
    assert bound["held"]["margin"] == 2.0 and bound["held"]["n_changes_effective"] == bound["n_changes_effective"]
    assert "gcc: bound, held" in output
    assert 0.0 <= bound["f1_effective"] <= 1.0 and bound["map_accuracy_effective"] > 0.5
    line = next(row for row in output.splitlines() if row.startswith("gcc: bound"))
    assert line.split()[2:4] == ["-", "-"]  # no return of its own
    assert "privileged" in output and "| `gcc: bound` | - | - |" in (tmp_path / "t.md").read_text()


def test_bound_hazards_are_the_drawn_and_the_effective_segments():
    from sb3_secbad.cli import evaluate

    env = evaluate.make_eval_env("SeCBAD-CheetahDir-v0", {}, None)
    drawn, effective = evaluate.bound_hazard(env, "env"), evaluate.bound_hazard(env, "effective")
    assert drawn == ClippedNormalHazard(80.0, 20.0, 10)
    # half of CheetahDir's redraws keep the direction: effective segments last about twice as long
    assert 1.8 < effective.mean_length() / drawn.mean_length() < 2.2
    with pytest.raises(SystemExit, match="--bound-hazard: expected one of"):
        evaluate.bound_hazard(env, "exact")
    env.close()


def test_bound_of_an_env_without_a_reward_likelihood_is_a_one_line_error():
    from sb3_secbad.cli import evaluate

    env = evaluate.make_eval_env("SeCBAD-GridWorld-v0", {}, None)
    with pytest.raises(SystemExit, match="SeCBAD-GridWorld-v0 declares no reward likelihood; envs with one: "):
        evaluate.check_bound_env(env)
    env.close()
    replay = evaluate.make_eval_env("SeCBAD-RTC-v0", {}, None, env_kwargs={"trace": str(TRACE)})
    with pytest.raises(SystemExit, match="a replayed RTC trace has no context process to bound"):
        evaluate.check_bound_env(replay)
    replay.close()


# ---------------------------------------------------------------- the Gaussian reading


def test_normal_quadrature_integrates_the_normal_moments_exactly():
    from envs.likelihood import normal_quadrature

    nodes, weights = normal_quadrature(5)
    # E[Z^k] of the standard normal: 0 for odd k, (k - 1)!! for even k; exact up to degree 9
    for power, moment in enumerate([1, 0, 1, 0, 3, 0, 15, 0, 105, 0]):
        assert weights @ nodes**power == pytest.approx(moment, abs=1e-9)
    with pytest.raises(ValueError, match="n_points: expected an integer >= 1, got 0"):
        normal_quadrature(0)


GAUSSIAN_CASES = MUJOCO_CASES + [("SeCBAD-CheetahDir-v0", {"x_velocity": -1.3, "reward_ctrl": -0.2}, 1.0)]


@pytest.mark.parametrize("env_id, info, latent", GAUSSIAN_CASES)
def test_task_moments_match_monte_carlo_of_the_env_reward(env_id, info, latent):
    """The vectorised task terms equal the env's own per-context computation, and the quadrature's
    conditional mean and std equal a Monte Carlo of the env's reward over the context noise."""
    env = gym.make(env_id).unwrapped
    rng = np.random.default_rng(1)
    noisy = latent + max(env.process.noise_std, 0.1) * rng.standard_normal((64, 1))
    np.testing.assert_allclose(env._task_terms(info, noisy), [env._task_term(info, x) for x in noisy], rtol=1e-12)
    draws = latent + env.process.noise_std * rng.standard_normal(50_000)
    base_terms = sum(value for key, value in info.items() if key.startswith("reward_"))
    tasks = np.array([env.reward_given_context(info, np.array([x])) for x in draws]) - base_terms
    mean, std = env.task_moments(info, np.array([[latent], [latent + 0.5]]))
    assert mean[0] == pytest.approx(tasks.mean(), abs=4 * tasks.std() / np.sqrt(tasks.size) + 1e-9)
    assert std[0] == pytest.approx(tasks.std(), rel=0.03, abs=1e-9)
    # the Gaussian reading: log N(task; mean_c, s^2), s the conditional std or a constant
    reward = base_terms + float(tasks[0])
    exact_std = env.gaussian_reward_log_likelihood(reward, info, np.array([[latent]]))[0]
    scale = np.hypot(std[0], REWARD_RESOLUTION)
    assert exact_std == pytest.approx(-0.5 * ((tasks[0] - mean[0]) / scale) ** 2 - np.log(scale * np.sqrt(2 * np.pi)))
    constant = env.gaussian_reward_log_likelihood(reward, info, np.array([[latent], [latent + 0.5]]), std=0.3)
    expected = -0.5 * ((tasks[0] - mean) / 0.3) ** 2 - np.log(0.3 * np.sqrt(2 * np.pi))
    np.testing.assert_allclose(constant, expected, rtol=1e-12)
    env.close()


def test_gaussian_reading_errors():
    env = gym.make("SeCBAD-CheetahVel-v0").unwrapped
    info = {"x_velocity": 1.0, "reward_ctrl": 0.0}
    with pytest.raises(ValueError, match="std: expected a finite float > 0 or None, got -0.1"):
        env.gaussian_reward_log_likelihood(0.0, info, np.zeros((1, 1)), std=-0.1)
    with pytest.raises(NotImplementedError, match="AntVelEnv declares no reward likelihood"):
        gym.make("SeCBAD-AntVel-v0").unwrapped.gaussian_reward_log_likelihood(0.0, info, np.zeros((1, 2)))


def test_bound_likelihood_names_and_the_episode_rows_they_record():
    from sb3_secbad.cli import evaluate

    assert evaluate.parse_bound_likelihood("exact") is None
    assert evaluate.parse_bound_likelihood("gaussian") == "moment"
    assert evaluate.parse_bound_likelihood("gaussian:0.15") == 0.15
    for bad in ("gaussian:0", "gaussian:x", "normal:0.1", "gaussian:"):
        with pytest.raises(SystemExit, match="--bound-likelihood: expected 'exact', 'gaussian' or 'gaussian:STD'"):
            evaluate.parse_bound_likelihood(bad)
    env = evaluate.make_eval_env("SeCBAD-CheetahVel-v0", {}, None)
    grid, _ = evaluate.check_bound_env(env)
    model = evaluate.ZeroActionPolicy(env)
    rows = {
        name: evaluate.run_episode(model, env, 3, True, bound_grid=grid, bound_likelihood=name).extras["bound_log_likelihood"]
        for name in ("exact", "gaussian:0.25", "gaussian:0.5")
    }
    # two constant stds around the same mean: (row + log(s sqrt(2 pi))) s^2 = -(task - mean)^2 / 2 for both
    offsets = {s: (rows[f"gaussian:{s}"][1:] + np.log(s * np.sqrt(2 * np.pi))) * s**2 for s in (0.25, 0.5)}
    np.testing.assert_allclose(offsets[0.25], offsets[0.5], rtol=1e-9, atol=1e-12)
    assert np.all(offsets[0.25] <= 0) and not np.allclose(rows["exact"], rows["gaussian:0.25"])
    env.close()
