"""SeCBAD-PointMaze-v0 and SeCBAD-AntMaze-v0 on gymnasium-robotics."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_envs import rollout

import envs  # noqa: F401  (registers the ids)

MAZES = {"SeCBAD-PointMaze-v0": 4, "SeCBAD-AntMaze-v0": 29}


@pytest.mark.parametrize("env_id", MAZES)
def test_checkers_and_spaces(env_id):
    env = gym.make(env_id)
    gymnasium_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    assert env.observation_space.shape == (MAZES[env_id],)
    assert env.spec.max_episode_steps == 200


@pytest.mark.parametrize("env_id", MAZES)
def test_determinism_reward_and_goal_changes(env_id):
    env = gym.make(env_id, segment_distribution="fixed", segment_params={"length": 15}, noise_std=0.2)
    first, second = rollout(env, 3, 60), rollout(env, 3, 60)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])
    goals = set()
    for t, (reward, info) in enumerate(zip(first[1], first[2][1:]), start=1):
        # documented reward: minus the distance to the noisy goal x_t, which is within noise of the goal
        assert reward == pytest.approx(-np.linalg.norm(info["position"] - info["context"]), abs=1e-5)
        assert (
            abs(reward + np.linalg.norm(info["position"] - info["latent_context"]))
            <= np.linalg.norm(info["context"] - info["latent_context"]) + 1e-5
        )
        assert info["segment_length"] == t % 15 + 1
        goals.add(tuple(info["latent_context"]))
        if info["segment_start"]:
            # the goal moves, the agent does not jump
            previous = first[2][t - 1]["position"] if t > 1 else first[0][0][:2]
            assert np.linalg.norm(info["position"] - previous) < 0.5
    assert len(goals) >= 2


@pytest.mark.parametrize("env_id", MAZES)
def test_observation_holds_no_goal(env_id):
    """Two different goal sequences, the same seed and actions: identical observations."""
    env = gym.make(env_id)
    base = rollout(env, 5, n_steps=30)
    env.unwrapped.goal_locations = env.unwrapped.goal_locations[::-1].copy()
    flipped = rollout(env, 5, n_steps=30)
    assert not np.array_equal(base[2][0]["latent_context"], flipped[2][0]["latent_context"])
    np.testing.assert_array_equal(base[0], flipped[0])


def test_maze_arguments():
    with pytest.raises(ValueError, match="'continuing_task' is fixed by the task"):
        gym.make("SeCBAD-PointMaze-v0", continuing_task=False)
    with pytest.raises(ValueError, match="maze_map: expected at least 2 goal cells"):
        gym.make("SeCBAD-PointMaze-v0", maze_map=[[1, 1, 1], [1, 0, 1], [1, 1, 1]])
    with pytest.raises(ValueError, match="noise_std: expected a float >= 0"):
        gym.make("SeCBAD-PointMaze-v0", noise_std=-1.0)
    closed = [[1, 1, 1, 1], [1, 0, 0, 1], [1, 1, 1, 1]]
    assert gym.make("SeCBAD-PointMaze-v0", maze_map=closed).unwrapped.goal_locations.shape == (2, 2)
