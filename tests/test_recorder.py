"""EpisodeRecorder: rows per env, growth by doubling, finished episodes."""

import numpy as np
import pytest

from sb3_secbad.ppo.recorder import EpisodeRecorder


def append_step(recorder, envs, step, posterior=None):
    n = recorder.n_envs
    recorder.append(
        np.asarray(envs, dtype=np.int64),
        obs=np.full((n, 2), step, np.float32) + np.arange(n)[:, None] * 1000,
        contexts=np.full((n, 1), -step, np.float32),
        segment_start=np.full(n, step == 0),
        true_length=np.full(n, step + 1),
        map_length=np.full(n, step + 2),
        latent_context=np.zeros((n, 1), np.float32),
        posterior=posterior,
    )


def test_rows_follow_each_env_and_survive_growth():
    recorder = EpisodeRecorder(n_envs=2, obs_dim=2, action_dim=1)
    for step in range(300):  # past the initial 256 rows
        append_step(recorder, [0, 1] if step < 100 else [0], step)
        if step < 299:
            recorder.complete_last_rows(np.full((2, 1), step, np.float32), np.full(2, 0.5 * step, np.float32))
    assert recorder.arrays["obs"].shape[1] == 512 and list(recorder.steps) == [300, 100]
    episode = recorder.finish(0)
    np.testing.assert_array_equal(episode["obs"][:, 0], np.arange(300))
    np.testing.assert_array_equal(episode["contexts"][:, 0], -np.arange(300))
    np.testing.assert_array_equal(episode["actions"][:-1, 0], np.arange(299))
    assert episode["actions"][-1, 0] == 0.0 and episode["rewards"][-1] == 0.0  # the last state has no action
    np.testing.assert_array_equal(episode["true_length"], np.arange(300) + 1)
    assert episode["segment_start"][0] and not episode["segment_start"][1:].any()
    assert list(recorder.steps) == [0, 100]
    # the other env's rows are untouched, its last action included
    assert recorder.arrays["obs"][1, 99, 0] == 1099.0


def test_finished_episode_is_a_copy():
    recorder = EpisodeRecorder(n_envs=1, obs_dim=2, action_dim=1)
    append_step(recorder, [0], 0)
    append_step(recorder, [0], 1)
    episode = recorder.finish(0)
    append_step(recorder, [0], 7)
    assert episode["obs"][0, 0] == 0.0 and len(episode["obs"]) == 2


def test_posterior_slots_become_a_table_that_widens():
    recorder = EpisodeRecorder(n_envs=2, obs_dim=2, action_dim=1, posterior_width=4)
    # slots as the filter keeps them: (lengths, probabilities), 0 marks an empty slot
    first = (np.array([[1, 0, 0], [1, 0, 0]]), np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32))
    append_step(recorder, [0, 1], 0, posterior=first)
    assert recorder.fit_posterior_width(3) == 4
    assert recorder.fit_posterior_width(5) == 10
    second = (np.array([[1, 2, 6], [2, 0, 0]]), np.array([[0.25, 0.5, 0.25], [1.0, 0.0, 0.0]], np.float32))
    append_step(recorder, [0, 1], 1, posterior=second)
    episode = recorder.finish(0)
    expected = np.zeros((2, 10), np.float32)
    expected[0, 0] = 1.0
    expected[1, [0, 1, 5]] = [0.25, 0.5, 0.25]
    np.testing.assert_array_equal(episode["posterior"], expected)
    assert "posterior_lengths" not in episode and "posterior_probs" not in episode
    np.testing.assert_array_equal(recorder.finish(1)["posterior"][:, :3], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_without_posterior_width_no_posterior_is_recorded():
    recorder = EpisodeRecorder(n_envs=1, obs_dim=2, action_dim=1)
    append_step(recorder, [0], 0)
    assert not recorder.records_posterior and "posterior" not in recorder.finish(0)


@pytest.mark.parametrize("envs", [[], [0]])
def test_append_to_no_env_or_one(envs):
    recorder = EpisodeRecorder(n_envs=2, obs_dim=2, action_dim=1)
    append_step(recorder, envs, 0)
    assert list(recorder.steps) == [len(envs), 0]


def test_finished_episodes_leave_their_traces_for_the_detection_statistics():
    recorder = EpisodeRecorder(n_envs=2, obs_dim=2, action_dim=1)
    for step in range(3):
        append_step(recorder, [0, 1], step)
        recorder.complete_last_rows(np.zeros((2, 1), np.float32), np.full(2, step, np.float32))
    recorder.finish(1)
    (trace,) = recorder.pop_traces()
    assert trace.true_length.tolist() == [1, 2, 3] and trace.map_length.tolist() == [2, 3, 4]
    assert trace.segment_start.tolist() == [True, False, False] and trace.reward.tolist() == [0.0, 1.0, 0.0]
    assert recorder.pop_traces() == []  # taken once
    # an episode without the truth (true length 0: the env wrote no info contract) gives none
    recorder.arrays["true_length"][0] = 0
    recorder.finish(0)
    assert recorder.pop_traces() == []
