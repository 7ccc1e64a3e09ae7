"""Exact grid-world beliefs: against brute-force enumeration, and segment-aware vs vanilla."""

import itertools
import math
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.gridworld import walk_fixed_path as walk
from sb3_secbad.inference import ClippedNormalHazard, categorical_segment_posterior, episode_belief, hazard_from_spec

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def brute_force(log_likelihood, hazard_fn, prior=None):
    """p(G_t = g | data) and p(c_t = k | data) by summing over every change-point set, each
    segment's context integrated over the hypotheses with ``prior`` (default uniform)."""
    likelihood = np.exp(log_likelihood)
    n_steps, n_goals = likelihood.shape
    prior = np.full(n_goals, 1.0 / n_goals) if prior is None else np.asarray(prior) / np.sum(prior)
    lengths, beliefs = np.zeros((n_steps, n_steps)), np.zeros((n_steps, n_goals))
    for t in range(1, n_steps + 1):
        joint = np.zeros((t, n_goals))
        for changes in itertools.product([False, True], repeat=t - 1):
            starts = [0] + [s + 1 for s, c in enumerate(changes) if c]
            weight, run = 1.0, 1
            for change in changes:
                h = hazard_fn(run)
                weight *= h if change else 1.0 - h
                run = 1 if change else run + 1
            if weight == 0.0:
                continue
            bounds = starts + [t]
            for a, b in zip(bounds[:-2], bounds[1:-1]):
                weight *= prior @ likelihood[a:b].prod(axis=0)
            last = prior * likelihood[bounds[-2] : t].prod(axis=0)
            joint[t - starts[-1] - 1] += weight * last
        joint /= joint.sum()
        lengths[t - 1, :t] = joint.sum(axis=1)
        beliefs[t - 1] = joint.sum(axis=0)
    return lengths, beliefs


@pytest.mark.parametrize(
    "hazard, hazard_fn",
    [
        (0.3, lambda k: 0.3),
        # segments of at least 2 steps: H(1) = 0
        (ClippedNormalHazard(3.0, 1.5, 2), lambda k: ClippedNormalHazard(3.0, 1.5, 2)(np.array([k]))[0]),
    ],
)
def test_exact_belief_matches_brute_force(hazard, hazard_fn):
    _, _, log_likelihood, _ = walk(
        seed=2, n_steps=8, shape=(2, 3), p0=0.8, p1=0.3, segment_distribution="fixed", segment_params={"length": 3}
    )
    expected_lengths, expected_beliefs = brute_force(log_likelihood, hazard_fn)
    lengths, beliefs = categorical_segment_posterior(log_likelihood, hazard)
    np.testing.assert_allclose(lengths, expected_lengths, atol=1e-10, rtol=0)
    np.testing.assert_allclose(beliefs, expected_beliefs, atol=1e-10, rtol=0)


def test_vanilla_belief_is_the_single_segment_posterior():
    _, _, log_likelihood, _ = walk(seed=1, n_steps=30)
    expected = np.exp(np.cumsum(log_likelihood, axis=0))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(episode_belief(log_likelihood), expected, atol=1e-12)
    # a hazard of ~0 never changes segments, so SeCBAD's belief reduces to the vanilla one
    _, no_change = categorical_segment_posterior(log_likelihood, 1e-12)
    np.testing.assert_allclose(no_change, expected, atol=1e-9)


def test_goal_log_likelihood():
    env = gym.make("SeCBAD-GridWorld-v0", p0=0.7, p1=0.2).unwrapped
    on_goal = env.goal_cells.tolist().index([1, 2])
    values = np.exp(env.goal_log_likelihood((1, 2), 1.0))
    assert values[on_goal] == pytest.approx(0.7) and np.allclose(np.delete(values, on_goal), 0.2)
    values = np.exp(env.goal_log_likelihood((1, 2), 0.0))
    assert values[on_goal] == pytest.approx(0.3) and np.allclose(np.delete(values, on_goal), 0.8)


def test_segment_aware_belief_beats_vanilla_after_a_change():
    gains = []
    for seed in range(6):
        env, goals, log_likelihood, true_length = walk(seed=seed, n_steps=300)
        first_change = int(np.flatnonzero(true_length == 1)[1])
        _, secbad = categorical_segment_posterior(log_likelihood, hazard_from_spec(env.segment_spec))
        vanilla = episode_belief(log_likelihood)
        after = np.arange(first_change, 300)
        gains.append(secbad[after, goals[after]].mean() - vanilla[after, goals[after]].mean())
    assert np.mean(gains) > 0.1
    assert sum(gain > 0 for gain in gains) >= 5


def test_figure_script_writes_png(tmp_path):
    out = tmp_path / "belief.png"
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "gridworld_belief_figure.py"), "--steps", "120", "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stat().st_size > 10_000
    assert "mean belief on the true goal: vanilla" in result.stdout


def test_bad_log_likelihood():
    with pytest.raises(ValueError, match="log_likelihood: expected a \\(T, K\\) array, got shape \\(5,\\)"):
        categorical_segment_posterior(np.zeros(5), 0.1)
    with pytest.raises(ValueError, match="row 1 is -inf for every hypothesis"):
        categorical_segment_posterior(np.array([[0.0, 0.0], [-math.inf, -math.inf]]), 0.1)
    with pytest.raises(ValueError, match="log_prior: expected a \\(2,\\) array"):
        episode_belief(np.zeros((3, 2)), log_prior=np.zeros(3))
