"""The registered environments: checkers, info contract, determinism, segment statistics, rewards."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import envs
from envs import OracleContextObservation, PreviousRewardObservation, StepVelocityObservation
from sb3_secbad.inference import hazard_from_spec

#: the MuJoCo tasks (the wrapped classic-control example, SeCBAD-PendulumMass-v0, has tests of its own)
MUJOCO_IDS = [env_id for env_id in envs.ENV_IDS if not any(name in env_id for name in ("GridWorld", "RTC", "Pendulum"))]
#: the paper's five locomotion tasks (the mazes have their own tests)
TASK_IDS = [env_id for env_id in MUJOCO_IDS if "Maze" not in env_id]


@pytest.mark.parametrize("env_id", list(envs.ENV_IDS))
def test_checkers(env_id):
    env = gym.make(env_id)
    # MuJoCo's "human" render mode needs a display, which CI lacks, and Pendulum's needs pygame
    checked = env
    while not isinstance(checked, envs.PiecewiseContextWrapper) and checked is not checked.unwrapped:
        checked = checked.env  # a wrapped env (the example of envs.piecewise): the wrapper itself
    checked = checked if isinstance(checked, envs.PiecewiseContextWrapper) else env.unwrapped
    gymnasium_check_env(checked, skip_render_check=env_id in MUJOCO_IDS or "Pendulum" in env_id)
    sb3_check_env(checked)
    assert env.spec.max_episode_steps == 200


def rollout(env, seed, n_steps, action_seed=0):
    """Observations, rewards and infos for a fixed action sequence."""
    action_space = env.action_space
    action_space.seed(action_seed)
    actions = [action_space.sample() for _ in range(n_steps)]
    observation, info = env.reset(seed=seed)
    observations, rewards, infos = [observation], [], [info]
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action)
        observations.append(observation)
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), infos


@pytest.mark.parametrize("env_id", list(envs.ENV_IDS))
def test_info_contract_and_seeded_determinism(env_id):
    env = gym.make(env_id, segment_distribution="fixed", segment_params={"length": 7})
    first = rollout(env, seed=3, n_steps=40)
    second = rollout(env, seed=3, n_steps=40)
    other = rollout(env, seed=4, n_steps=40)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])

    def contexts(run):
        return np.concatenate([info["context"] for info in run[2]])

    assert not np.array_equal(contexts(first), contexts(other))
    for t, (info, again) in enumerate(zip(first[2], second[2])):
        for key in ("context", "latent_context", "segment_start", "segment_length"):
            np.testing.assert_array_equal(info[key], again[key])
        assert info["context"].dtype == np.float32 and info["latent_context"].dtype == np.float32
        assert info["segment_length"] == t % 7 + 1
        assert info["segment_start"] is (t % 7 == 0)
    assert first[2][0]["context"] is not first[2][1]["context"]
    assert env.get_wrapper_attr("segment_spec") == {"name": "fixed", "length": 7}


@pytest.mark.parametrize(
    "distribution, params",
    [
        ("clipped_normal", {}),
        ("clipped_normal", {"mean": 30, "std": 8, "min_length": 5}),
        ("geometric", {"rate": 0.1}),
        ("fixed", {"length": 13}),
    ],
)
def test_segment_statistics(distribution, params):
    n_steps = 20_000
    env = gym.make("SeCBAD-GridWorld-v0", max_episode_steps=n_steps, segment_distribution=distribution, segment_params=params)
    _, info = env.reset(seed=0)
    lengths, previous, completed = [], info, []
    for _ in range(n_steps - 1):
        _, _, _, _, info = env.step(env.action_space.sample())
        if info["segment_start"]:
            completed.append(previous["segment_length"])
        else:
            assert info["segment_length"] == previous["segment_length"] + 1
            np.testing.assert_array_equal(info["latent_context"], previous["latent_context"])
        assert info["segment_start"] == (info["segment_length"] == 1)
        lengths.append(info["segment_length"])
        previous = info
    spec = env.get_wrapper_attr("segment_spec")
    expected = {
        "clipped_normal": lambda: hazard_from_spec(spec).mean_length(),
        "geometric": lambda: 1 / spec["rate"],
        "fixed": lambda: spec["length"],
    }[distribution]()
    assert abs(np.mean(completed) - expected) < 0.05 * expected
    if distribution == "clipped_normal":
        assert min(completed) >= spec["min_length"]


def test_clipped_normal_default_is_the_reference_process():
    env = gym.make("SeCBAD-AntDir-v0")
    assert env.get_wrapper_attr("segment_spec") == {"name": "clipped_normal", "mean": 80.0, "std": 20.0, "min_length": 10}
    assert abs(hazard_from_spec(env.get_wrapper_attr("segment_spec")).mean_length() - 79.5) < 0.01


def planar(info, direction):
    v = np.array([info["x_velocity"], info["y_velocity"]])
    perpendicular = np.array([-direction[1], direction[0]])
    return v @ direction, abs(v @ perpendicular)


def expected_task_term(env_id, info):
    x = info["context"].astype(np.float64)
    if env_id == "SeCBAD-AntDir-v0":
        forward, sideways = planar(info, np.array([np.cos(x[0]), np.sin(x[0])]))
        return forward - 0.2 * sideways
    if env_id == "SeCBAD-AntVel-v0":
        speed = np.hypot(*x)
        forward, sideways = planar(info, x / speed)
        return forward - 0.3 * sideways if forward < speed else -forward + 2 * speed - 0.3 * sideways
    if env_id == "SeCBAD-CheetahDir-v0":
        return x[0] * info["x_velocity"]
    if env_id == "SeCBAD-CheetahVel-v0":
        return -abs(x[0] - info["x_velocity"])
    return -abs(info["x_position"] - x[0])


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_reward_formulas(env_id):
    env = gym.make(env_id)
    _, _, infos = rollout(env, seed=5, n_steps=60)
    observations_checked = 0
    for info in infos[1:]:
        task = expected_task_term(env_id, info)
        # the context is float32 in info, float64 inside the env
        assert info["reward_task"] == pytest.approx(task, abs=1e-4)
        observations_checked += 1
    assert observations_checked > 10
    _, rewards, infos = rollout(env, seed=5, n_steps=60)
    for reward, info in zip(rewards, infos[1:]):
        base = sum(float(info.get(key, 0.0)) for key in ("reward_ctrl", "reward_contact", "reward_survive"))
        assert reward == pytest.approx(base + info["reward_task"], abs=1e-9)


def test_cheetah_goal_observation_holds_x_position():
    env = gym.make("SeCBAD-CheetahGoal-v0")
    observation, _ = env.reset(seed=0)
    assert observation.shape == (18,)
    observation, _, _, _, info = env.step(env.action_space.sample())
    assert observation[0] == info["x_position"]


@pytest.mark.parametrize(
    "env_id, range_name", [("SeCBAD-CheetahVel-v0", "velocity_range"), ("SeCBAD-AntDir-v0", "direction_range")]
)
def test_observation_does_not_contain_the_context(env_id, range_name):
    """Same seed and actions, different context ranges: identical observations, different contexts."""
    low_env = gym.make(env_id, **{range_name: (0.0, 1.0)})
    high_env = gym.make(env_id, **{range_name: (2.0, 3.0)})
    low, high = rollout(low_env, 1, 30), rollout(high_env, 1, 30)
    np.testing.assert_array_equal(low[0], high[0])
    assert all(a["context"][0] < 1.5 < b["context"][0] for a, b in zip(low[2], high[2]))


def test_subproc_vec_env_two_workers():
    # "envs:" makes gymnasium import the package inside each worker process
    vec_env = make_vec_env("envs:SeCBAD-CheetahVel-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        vec_env.reset()
        for _ in range(5):
            _, rewards, _, infos = vec_env.step(np.stack([vec_env.action_space.sample() for _ in range(2)]))
        assert rewards.shape == (2,)
        assert infos[0]["context"].shape == (1,) and infos[0]["segment_length"] == 6
        assert infos[0]["latent_context"][0] != infos[1]["latent_context"][0]
    finally:
        vec_env.close()


def test_pickle_round_trip_keeps_arguments():
    env = gym.make("SeCBAD-AntVel-v0", noise_std=0.5, velocity_range=(-1.0, 1.0)).unwrapped
    clone = pickle.loads(pickle.dumps(env))
    assert type(clone) is type(env)
    assert clone.process.noise_std == 0.5
    assert clone.latent_context_space.high[0] == 1.0


@pytest.mark.parametrize("env_id", ["SeCBAD-GridWorld-v0", "SeCBAD-AntDir-v0", "SeCBAD-RTC-v0"])
def test_oracle_wrapper_appends_latent_context(env_id):
    env = OracleContextObservation(gym.make(env_id))
    observation, info = env.reset(seed=0)
    base_dim = env.env.observation_space.shape[0]
    assert observation.shape == (base_dim + info["latent_context"].shape[0],)
    np.testing.assert_array_equal(observation[base_dim:], info["latent_context"])
    observation, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(observation[base_dim:], info["latent_context"])
    assert env.observation_space.contains(observation)


@pytest.mark.parametrize(
    "env_id, keys, position",
    [
        ("SeCBAD-AntDir-v0", ("x_velocity", "y_velocity"), lambda base: base.get_body_com("torso")[:2]),
        ("SeCBAD-CheetahVel-v0", ("x_velocity",), lambda base: base.data.qpos[:1]),
    ],
)
def test_step_velocity_wrapper_appends_the_velocity_the_reward_reads(env_id, keys, position):
    env = StepVelocityObservation(gym.make(env_id), keys=keys)
    base = env.unwrapped
    base_dim = env.env.observation_space.shape[0]
    observation, _ = env.reset(seed=0)
    np.testing.assert_array_equal(observation[base_dim:], np.zeros(len(keys)))
    env.action_space.seed(0)
    for _ in range(3):
        before = position(base).copy()
        observation, _, _, _, _ = env.step(env.action_space.sample())
        # the torso's displacement over the step's frames, from the simulator's state
        np.testing.assert_allclose(observation[base_dim:], (position(base) - before) / base.dt, rtol=1e-5)
        assert observation.shape == (base_dim + len(keys),) and env.observation_space.contains(observation)
    # inside PreviousRewardObservation, as the zoo's list puts it
    wrapped = PreviousRewardObservation(StepVelocityObservation(gym.make(env_id), keys=keys))
    assert wrapped.reset(seed=0)[0]["observation"].shape == (base_dim + len(keys),)


def test_step_velocity_wrapper_errors():
    with pytest.raises(KeyError, match=r"keys: the step's info has no \['y_velocity'\]; it has \[.*'x_velocity'"):
        env = StepVelocityObservation(gym.make("SeCBAD-CheetahVel-v0"))
        env.reset(seed=0)
        env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="keys: expected a non-empty sequence of info keys, got \\(\\)"):
        StepVelocityObservation(gym.make("SeCBAD-CheetahVel-v0"), keys=())
    with pytest.raises(ValueError, match="env: expected a flat Box observation space"):
        StepVelocityObservation(PreviousRewardObservation(gym.make("SeCBAD-CheetahVel-v0")))


@pytest.mark.parametrize(
    "env_id, kwargs, message",
    [
        ("SeCBAD-CheetahVel-v0", {"noise_std": -0.1}, "noise_std: expected a float >= 0, got -0.1"),
        (
            "SeCBAD-AntDir-v0",
            {"segment_distribution": "poisson"},
            "expected one of \\['clipped_normal', 'fixed', 'geometric'\\], got 'poisson'",
        ),
        (
            "SeCBAD-CheetahDir-v0",
            {"segment_params": {"mean": 5, "min_length": 10}},
            "'min_length' \\(10\\) must not exceed 'mean' \\(5\\)",
        ),
        (
            "SeCBAD-CheetahDir-v0",
            {"segment_params": {"rate": 0.1}},
            "'clipped_normal' takes \\['mean', 'min_length', 'std'\\], got unknown \\['rate'\\]",
        ),
        (
            "SeCBAD-GridWorld-v0",
            {"segment_distribution": "geometric", "segment_params": {"rate": 0}},
            "'rate' must lie in \\(0, 1\\]",
        ),
        (
            "SeCBAD-GridWorld-v0",
            {"goal_cells": [(0, 0), (4, 1)]},
            "goal_cells: expected cells with 0 <= row < 4 and 0 <= col < 5, got \\(4, 1\\)",
        ),
        ("SeCBAD-GridWorld-v0", {"start_cell": (0, 9)}, "start_cell: expected cells with 0 <= row < 4 and 0 <= col < 5"),
        ("SeCBAD-GridWorld-v0", {"p0": 0.1, "p1": 0.5}, "p0, p1: expected 0 <= p1 < p0 <= 1"),
        ("SeCBAD-CheetahGoal-v0", {"goal_range": (3.0, -3.0)}, "goal_range: expected finite low < high"),
        ("SeCBAD-AntVel-v0", {"nois_std": 0.1}, "unknown keyword arguments \\['nois_std'\\]; allowed: \\[.*'noise_std'.*\\]"),
    ],
)
def test_bad_arguments(env_id, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, **kwargs)


def test_gridworld_unknown_kwarg():
    with pytest.raises(ValueError, match="unknown keyword arguments \\['goal_cell'\\]; allowed: \\[.*'goal_cells'.*\\]"):
        gym.make("SeCBAD-GridWorld-v0", goal_cell=(0, 0))


def test_imports_stay_light():
    """``import sb3_secbad.inference`` loads no SB3, ``import envs`` no gymnasium-robotics (and so
    prints no notice) until a maze is used; the lazy names still resolve."""
    import subprocess
    import sys

    code = (
        "import sys, sb3_secbad.inference, envs\n"
        "assert 'stable_baselines3' not in sys.modules and 'sb3_contrib' not in sys.modules\n"
        "assert 'gymnasium_robotics' not in sys.modules\n"
        "import sb3_secbad\n"
        "assert sb3_secbad.ALGOS['secbad_ppo'] is sb3_secbad.SeCBADPPO\n"
        "assert envs.PointMazeSegmentEnv.__module__ == 'envs.mazes'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_every_env_reports_the_behaviour_its_context_is_about():
    import gymnasium as gym

    expected = {
        "SeCBAD-AntDir-v0": lambda env, info: np.arctan2(info["y_velocity"], info["x_velocity"]) % (2 * np.pi),
        "SeCBAD-AntVel-v0": lambda env, info: np.hypot(info["x_velocity"], info["y_velocity"]),
        "SeCBAD-CheetahDir-v0": lambda env, info: info["x_velocity"],
        "SeCBAD-CheetahVel-v0": lambda env, info: info["x_velocity"],
        "SeCBAD-CheetahGoal-v0": lambda env, info: info["x_position"],
        "SeCBAD-PointMaze-v0": lambda env, info: info["position"][0],
        "SeCBAD-AntMaze-v0": lambda env, info: info["position"][0],
    }
    for env_id in sorted(set(envs.ENV_IDS) - {"SeCBAD-PendulumMass-v0", "SeCBAD-PendulumGain-v0"}):  # wrapped: none
        env = gym.make(env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
        _, _, _, _, info = env.step(env.action_space.sample())
        value = env.unwrapped.context_behaviour(info)
        assert isinstance(value, float) and np.isfinite(value), env_id
        if env_id in expected:
            assert value == pytest.approx(float(expected[env_id](env, info))), env_id
        env.close()
    grid = gym.make("SeCBAD-GridWorld-v0", shape=(3, 4), start_cell=(2, 1))
    grid.reset(seed=0)
    _, _, _, _, info = grid.step(4)  # stay
    assert grid.unwrapped.context_behaviour(info) == 2 * 4 + 1


def test_antdir_unit_vector_context_is_the_angles_cos_and_sin():
    """context_features="unit_vector" changes what info["context"] holds, nothing else: same
    rewards and latent angles for the same seed and actions, (cos, sin) of the angle-mode context."""
    angle = gym.make("SeCBAD-AntDir-v0")
    vector = gym.make("SeCBAD-AntDir-v0", context_features="unit_vector")
    _, info_a = angle.reset(seed=3)
    _, info_v = vector.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-1, 1, angle.action_space.shape).astype(np.float32)
        _, reward_a, _, _, info_a = angle.step(action)
        _, reward_v, _, _, info_v = vector.step(action)
        assert reward_a == reward_v and info_a["latent_context"] == info_v["latent_context"]
        x = float(info_a["context"][0])
        np.testing.assert_allclose(info_v["context"], [np.cos(x), np.sin(x)], rtol=1e-6, atol=1e-6)
        assert info_v["context"].dtype == np.float32


def test_antdir_unit_vector_prior_moments_match_monte_carlo():
    env = gym.make("SeCBAD-AntDir-v0", context_features="unit_vector", direction_range=(0.5, 2.0)).unwrapped
    theta = np.random.default_rng(1).uniform(0.5, 2.0, 400_000)
    samples = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    np.testing.assert_allclose(env.context_prior["mean"], samples.mean(axis=0), atol=3e-3)
    np.testing.assert_allclose(env.context_prior["std"], samples.std(axis=0), atol=3e-3)
    with pytest.raises(ValueError, match=r"context_features: expected one of \['angle', 'unit_vector'\], got 'degrees'"):
        gym.make("SeCBAD-AntDir-v0", context_features="degrees")
